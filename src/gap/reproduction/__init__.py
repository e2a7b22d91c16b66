"""The reproduction: `gap reproduce`'s presets, its pipeline of stages over the experiments
of `gap.experiments`, the seed-pooled analysis of its cells, and the report. Nothing below
this package imports it."""
