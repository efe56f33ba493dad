"""Training runs: request one, read its progress, set a project's training triggers."""
