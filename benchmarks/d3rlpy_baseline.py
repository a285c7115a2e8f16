"""The d3rlpy release the speed benchmarks compare with, imported only if it is installed.

Install it with the ``bench`` extra, then d3rlpy itself without its pins (it pins
gymnasium 1.0.0, robotime 1.4.0):

    pip install -e '.[bench]' && pip install --no-deps d3rlpy==2.8.1
"""

from __future__ import annotations

from types import ModuleType

D3RLPY_VERSION = "2.8.1"


def import_d3rlpy() -> tuple[ModuleType | None, str | None]:
    """d3rlpy and None, or None and why it cannot be used."""
    try:
        import d3rlpy
    except ImportError as error:
        return None, f"d3rlpy is not installed ({error}); see benchmarks/d3rlpy_baseline.py for how to install it"
    if d3rlpy.__version__ != D3RLPY_VERSION:
        return None, f"d3rlpy {d3rlpy.__version__} is installed; the benchmarks compare with {D3RLPY_VERSION}"
    return d3rlpy, None
