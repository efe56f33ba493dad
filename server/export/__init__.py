"""Label export (recouple_core dataset file, JSON Lines) and project statistics."""
