"""Trajectory upload, validation, storage and video serving."""
