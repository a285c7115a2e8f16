"""Studies: many runs and the reports made from their stored results."""
