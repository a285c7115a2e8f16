"""Entries: the strings that name an environment or a teacher of one's own, on the command line
(``--env ENTRY``, ``--teacher ENTRY``) and in every file a run writes.

An env entry is a registered Gymnasium id (``InvertedPendulum-v5``; ``package:Env-v0`` imports
``package`` first, as ``gymnasium.make`` does) or ``module:attribute``, a callable that returns a
``gymnasium.Env`` when called with the entry's keyword arguments. A teacher entry is
``module:attribute``, the teacher itself. The module is found on ``sys.path`` or in the working
directory, or is a Python file given by its path (``examples/pendulum_teacher.py:pd``); dots in
the attribute reach inside it (``my_robots:Arm.make``).

An object given in Python (``train(config, out, env=..., teacher=...)``) is recorded by the entry
that rebuilds it where there is one: an env that ``gymnasium.make`` built from a registered id and
nobody wrapped since (its id and the keyword arguments it was made with), a teacher importable
under its own module and name. Any other object is recorded by its name in angle brackets
(``<ReacherTask>``), which no command can rebuild: a command that needs it says to pass the entry.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
import re
import sys
from pathlib import Path
from types import ModuleType
from typing import Any, Mapping

import gymnasium as gym

ENTRY = re.compile(r"^(?P<module>[^:<>]+):(?P<attribute>[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*)$")
FLAGS = {"env": "--env ENTRY", "teacher": "--teacher ENTRY"}  # what a command takes instead
_FILES: dict[Path, ModuleType] = {}  # the modules loaded from files, by their absolute paths


class EntryError(ValueError):
    """An entry that names nothing this process can import, or an object no command can rebuild;
    the message says what to pass instead."""


def split_entry(text: str) -> tuple[str, str] | None:
    """The module (a name or a file's path) and the attribute of a ``module:attribute`` entry;
    None for any other string (a Gymnasium id, a teacher's name, a path)."""
    match = ENTRY.match(text)
    return None if match is None else (match["module"], match["attribute"])


def object_name(name: str) -> str:
    """How an object without an entry is recorded: its name in angle brackets."""
    return f"<{name}>"


def is_object_name(text: str) -> bool:
    return text.startswith("<") and text.endswith(">")


def _passing(what: str) -> str:
    return f"pass {FLAGS[what]} (or {what}= in Python)"


def object_error(text: str, what: str) -> EntryError:
    """The error of a run whose env or teacher was an object given in Python."""
    return EntryError(f"the {what} {text} was an object given in Python, which no command can rebuild; "
                      f"{_passing(what)}")


def not_importable(entry: str, what: str, err: BaseException) -> EntryError:
    """The error of an entry that does not import, with the error that stopped it in one line."""
    reason = (str(err).strip().splitlines() or [""])[0]
    return EntryError(f"the {what} entry {entry} is not importable ({type(err).__name__}: {reason}); "
                      f"{_passing(what)}")


def _is_file(module: str) -> bool:
    return module.endswith(".py") or "/" in module or os.sep in module


def _import_file(given: str) -> ModuleType:
    """The module of a Python file, loaded once per file; registered under its file's stem where
    no module of that name is loaded, so that the classes it defines know their module."""
    path = Path(given).resolve()
    if path in _FILES:
        return _FILES[path]
    if not path.is_file():
        raise FileNotFoundError(f"no file {given}")
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    registered = sys.modules.setdefault(path.stem, module) is module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        if registered:
            del sys.modules[path.stem]
        raise
    _FILES[path] = module
    return module


def _import(module: str) -> ModuleType:
    """A module by name, the working directory searched first as ``python -m`` would, or a file."""
    if _is_file(module):
        return _import_file(module)
    cwd = os.getcwd()
    added = cwd not in sys.path and "" not in sys.path
    if added:
        sys.path.insert(0, cwd)
    try:
        return importlib.import_module(module)
    finally:
        if added:
            sys.path.remove(cwd)


def load_attribute(entry: str, what: str) -> Any:
    """The attribute a ``module:attribute`` entry names, imported; an ``EntryError`` naming the
    entry, the reason and what to pass where it does not import (``what``: "env" or "teacher")."""
    if is_object_name(entry):
        raise object_error(entry, what)
    parts = split_entry(entry)
    if parts is None:
        raise EntryError(f"the {what} entry {entry} is not module:attribute; {_passing(what)}")
    try:
        found: Any = _import(parts[0])
        for name in parts[1].split("."):
            found = getattr(found, name)
    except Exception as err:  # any error of importing the user's code is that entry's
        raise not_importable(entry, what, err) from err
    return found


def check_env_entry(entry: str) -> None:
    """Fail with an ``EntryError`` where ``entry`` names no environment this process can build:
    its module does not import or lacks the attribute, or Gymnasium knows no such id. Nothing is built."""
    if split_entry(entry) is not None or is_object_name(entry):
        load_attribute(entry, "env")
        return
    try:
        gym.spec(entry)
    except Exception as err:  # gymnasium's NameNotFound, VersionNotFound, a module that does not import...
        raise not_importable(entry, "env", err) from err


def make_entry_env(entry: str, kwargs: Mapping[str, Any] | None = None) -> gym.Env:
    """The environment an env entry names, made with ``kwargs``: ``gymnasium.make(id, **kwargs)``
    (``max_episode_steps`` among them sets its time limit), or the callable called with them."""
    kwargs = dict(kwargs or {})
    if split_entry(entry) is None and not is_object_name(entry):
        check_env_entry(entry)
        return gym.make(entry, **kwargs)
    make = load_attribute(entry, "env")
    if not callable(make):
        raise EntryError(f"the env entry {entry} is a {type(make).__name__}, not a callable that returns a "
                         f"gymnasium.Env; {_passing('env')}")
    env = make(**kwargs)
    if not isinstance(env, gym.Env):
        raise EntryError(f"the env entry {entry} returned a {type(env).__name__}, not a gymnasium.Env; "
                         f"{_passing('env')}")
    return env


def env_entry_of(env: gym.Env) -> tuple[str, dict[str, Any]] | None:
    """The entry that rebuilds an env object, with its keyword arguments: for one that
    ``gymnasium.make`` built from a registered id and nobody wrapped since, the id and the keyword
    arguments beyond the registered ones (a time limit of its own as ``max_episode_steps``); None
    for any other env."""
    spec = env.spec
    if spec is None or spec.additional_wrappers:
        return None
    try:
        registered = gym.spec(spec.id)
    except Exception:  # an id registered by a module this process no longer finds
        return None
    if registered.entry_point != spec.entry_point:
        return None
    kwargs = {k: v for k, v in spec.kwargs.items() if k not in registered.kwargs or registered.kwargs[k] != v}
    if spec.max_episode_steps is not None and spec.max_episode_steps != registered.max_episode_steps:
        kwargs["max_episode_steps"] = spec.max_episode_steps
    try:
        json.dumps(kwargs)
    except TypeError:  # an argument no file can hold
        return None
    return spec.id, kwargs


def teacher_entry_of(teacher: Any) -> str | None:
    """The ``module:attribute`` entry that imports ``teacher`` itself (a module-level function or
    object, of a module on ``sys.path``, or of a file an entry loaded, by its absolute path), or None."""
    module, name = getattr(teacher, "__module__", None), getattr(teacher, "__qualname__", None)
    if not module or not name or "<" in name or module == "__main__":
        return None
    files = {mod: path for path, mod in _FILES.items()}
    loaded = sys.modules.get(module)
    entry = f"{files[loaded]}:{name}" if loaded in files else f"{module}:{name}"
    try:
        return entry if load_attribute(entry, "teacher") is teacher else None
    except EntryError:
        return None


def portable_entry(entry: str) -> str:
    """``entry`` as a record read from another working directory needs it (a Minari dataset's
    environment spec): a module given as a file by its absolute path; other entries as they are."""
    parts = split_entry(entry)
    if parts is None or not _is_file(parts[0]):
        return entry
    return f"{Path(parts[0]).resolve()}:{parts[1]}"
