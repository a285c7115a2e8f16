"""Test set-up: headless MuJoCo rendering, JAX on the CPU, and XLA's compiled programs kept on
disk for the whole run.

The tiny runs of the tests compile the same networks again and again, in this process and in
every process a test starts (the CLI, worker pools, Ray), and a compile costs more than such a
run's training. JAX's persistent compilation cache, keyed by the program, the compile options
and the versions, serves a program compiled once to every later process: the same programs, so
the same numbers.
"""

import os
import tempfile
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(Path(tempfile.gettempdir()) / f"robotime-tests-xla-{os.getuid()}"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
