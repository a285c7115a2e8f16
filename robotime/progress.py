"""Progress that every long-running command shares: a rich progress bar on a terminal,
plain lines when stderr is not one (a log file, CI), where a bar would be cut or held back
until the end."""

from __future__ import annotations

import contextlib
import sys
import time
from typing import Any, Iterator, TextIO

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

LINE_EVERY_S = 30.0


class _Silent:
    def add_task(self, *args, **kwargs) -> int:
        return 0

    def update(self, *args, **kwargs) -> None:
        pass


class _Lines:
    """The progress bar's interface as plain lines: one per task when it starts, at most
    one every ``every`` seconds while it runs, and one when it completes."""

    def __init__(self, stream: TextIO, every: float = LINE_EVERY_S) -> None:
        self.stream, self.every = stream, every
        self.tasks: list[dict[str, Any]] = []

    def add_task(self, description: str, total: float | None = None, completed: float = 0, **_: Any) -> int:
        self.tasks.append({"description": description, "total": total, "completed": completed,
                           "start": time.monotonic(), "last": None, "done": False})
        self._maybe_print(len(self.tasks) - 1)
        return len(self.tasks) - 1

    def update(self, task_id: int, advance: float | None = None, completed: float | None = None,
               description: str | None = None, total: float | None = None, **_: Any) -> None:
        task = self.tasks[task_id]
        if total is not None:
            task["total"] = total
        if completed is not None:
            task["completed"] = completed
        if advance is not None:
            task["completed"] += advance
        if description is not None:
            task["description"] = description
        self._maybe_print(task_id)

    def _maybe_print(self, task_id: int) -> None:
        task, now = self.tasks[task_id], time.monotonic()
        finished = task["total"] is not None and task["completed"] >= task["total"]
        due = task["last"] is None or now - task["last"] >= self.every
        if task["done"] or not (due or finished):
            return
        task["last"], task["done"] = now, finished
        count = f"{task['completed']:g}" + ("" if task["total"] is None else f"/{task['total']:g}")
        print(f"{task['description']} {count} [{now - task['start']:.0f} s]", file=self.stream, flush=True)


@contextlib.contextmanager
def progress_bar(enabled: bool = True) -> Iterator[Progress | _Lines | _Silent]:
    """A rich progress bar on stderr when it is a terminal, plain lines when it is not,
    or a silent stand-in when disabled."""
    if not enabled:
        yield _Silent()
        return
    if not sys.stderr.isatty():
        yield _Lines(sys.stderr)
        return
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns) as bar:
        yield bar
