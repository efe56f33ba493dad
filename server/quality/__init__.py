"""Annotator quality: gold pairs, repeats, agreement, side bias, speed, and the report."""
