"""Progress as plain lines where stderr is not a terminal."""

import io

from robotime.progress import _Lines, progress_bar


def test_without_a_terminal_progress_is_plain_lines_at_the_start_now_and_then_and_at_the_end(capsys):
    with progress_bar(True) as bar:  # pytest's captured stderr is not a terminal
        task = bar.add_task("teacher episodes", total=3)
        for _ in range(3):
            bar.update(task, advance=1)
    lines = capsys.readouterr().err.splitlines()
    assert lines[0].startswith("teacher episodes 0/3 [") and lines[-1].startswith("teacher episodes 3/3 [")
    assert len(lines) == 2  # the steps in between come sooner than one line every 30 s


def test_lines_come_as_often_as_asked_and_stop_once_a_task_completes():
    stream = io.StringIO()
    lines = _Lines(stream, every=0.0)
    task = lines.add_task("eval", total=2)
    lines.update(task, advance=1, description="eval success 1.00")
    lines.update(task, advance=1)
    lines.update(task, completed=2)  # finished already: nothing more
    assert [line.split(" [")[0] for line in stream.getvalue().splitlines()] == [
        "eval 0/2", "eval success 1.00 1/2", "eval success 1.00 2/2"]
