"""Settings: configuration fields that carry their own one-line documentation.

A configuration part (``NetworkConfig``, ``CriticConfig``, ``MpoConfig``, ``LearnerConfig``
and the run's own parts in ``robotime.config``) is a frozen dataclass whose fields are
made with ``setting``: the default is written there once, with the line that ``robotime
train --help`` shows and the choices it accepts. A field made with ``derived`` is filled
in where a run is built (from the environment or the method), so it is never stored or
given on the command line. A part checks its own values in ``__post_init__`` and raises
``ConfigError`` naming the setting (``bad``).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Iterator, Sequence


class ConfigError(ValueError):
    """A configuration that cannot work; the message names the setting and the fix."""


class IgnoredSetting(UserWarning):
    """A setting given a value that the run's method has no use for: the run goes on without it."""


def setting(default: Any, doc: str, choices: Sequence[Any] | None = None, kind: type | None = None) -> Any:
    """A dataclass field with its default, its one-line documentation and, for a setting
    that takes one of a few values, those values. ``kind``: the type of its values where the
    default is None and they are not numbers (``robotime.config.setting_kind``)."""
    metadata: dict[str, Any] = {"doc": doc}
    if choices is not None:
        metadata["choices"] = tuple(choices)
    if kind is not None:
        metadata["kind"] = kind
    return dataclasses.field(default=default, metadata=metadata)


def derived(default: Any, doc: str) -> Any:
    """A field that the code building a run fills in; not a user's setting."""
    return dataclasses.field(default=default, metadata={"doc": doc, "derived": True})


def is_setting(f: dataclasses.Field) -> bool:
    return "doc" in f.metadata and not f.metadata.get("derived", False)


def is_part(f: dataclasses.Field) -> bool:
    """A field holding a nested configuration part (for example ``LearnerConfig.network``)."""
    return f.default_factory is not dataclasses.MISSING and dataclasses.is_dataclass(f.default_factory)


def setting_fields(part: type) -> Iterator[tuple[tuple[str, ...], dataclasses.Field]]:
    """Every setting of a part and of the parts nested in it, with its attribute path."""
    for f in dataclasses.fields(part):
        if is_part(f):
            for path, inner in setting_fields(f.default_factory):
                yield (f.name, *path), inner
        elif is_setting(f):
            yield (f.name,), f


def bad(part: Any, name: str, why: str) -> ConfigError:
    """The error of one setting of ``part``: its name, its value and what to do."""
    return ConfigError(f"{name}={getattr(part, name)!r}: {why}")


def check_choices(part: Any) -> None:
    """Each setting of ``part`` (not of its nested parts) with choices holds one of them, or None
    where None is its default (a setting decided where the run is built)."""
    for f in dataclasses.fields(part):
        choices, value = f.metadata.get("choices"), getattr(part, f.name)
        if choices is not None and value not in choices and not (value is None and f.default is None):
            raise bad(part, f.name, f"choose one of {choices}")
