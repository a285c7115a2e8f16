"""Running policies on tasks: actors, evaluation, the budgeted training run."""
