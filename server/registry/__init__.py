"""The model registry: a project's versions, the active one, promotion and roll-back."""
