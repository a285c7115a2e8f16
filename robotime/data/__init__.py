"""Episode data: the on-disk store, its Minari export, and the learner's in-memory replay."""
