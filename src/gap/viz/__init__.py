"""Figures: the task picture and helpers shared by experiment plots."""
