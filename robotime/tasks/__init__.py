"""Tasks: gymnasium environments with dict observations."""
