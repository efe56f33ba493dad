"""The scoring endpoint: per-step rewards of posted trajectories with the active model."""
