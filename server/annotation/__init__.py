"""Pairs (queries), serving them to annotators, and recording their answers."""
