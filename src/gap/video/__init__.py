"""Real-data readers (BAIR pushing, RoboNet) for the action-conditioned video experiment."""
