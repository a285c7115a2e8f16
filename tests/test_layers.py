"""The package's floors (pyproject.toml, [tool.importlinter]) hold: no module imports one above it."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_each_floor_imports_only_the_floors_below_it():
    lint = Path(sys.executable).with_name("lint-imports")
    done = subprocess.run([str(lint), "--config", str(ROOT / "pyproject.toml")], cwd=ROOT, capture_output=True,
                          text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "1 kept, 0 broken" in done.stdout


def test_a_trained_policy_is_a_teacher_through_the_registered_loader():
    from robotime.policy import load_policy
    from robotime.teachers.registry import policy_loader

    assert policy_loader() is load_policy
