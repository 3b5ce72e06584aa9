"""`tandem run`'s terminal output: a status line from the task loop's reports, events counted by kind."""

from __future__ import annotations

import io

from messages.control import Event
from tandem.cli.run_status import EventTally, StatusLine, status_text
from tandem.task.loop import Progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _progress(k: int, name: str, cell_s: float) -> Progress:
    return Progress(k, 23, name, 1.234, -4.04, cell_s)


def test_status_text_names_the_primitive_the_goal_and_the_rate() -> None:
    text = status_text(_progress(3, "x+", 120.0), 5.83)
    assert text == "primitive 3 (plan 23) x+ · goal 1.23 m, -4.0° · cell 120 s · 5.8x real time"
    assert status_text(_progress(23, "", 900.0), None) == "done after 23 primitives · goal 1.23 m, -4.0° · cell 900 s"


def test_a_terminal_gets_one_line_rewritten_in_place() -> None:
    clock = iter([0.0, 10.0, 20.0])
    term = _Terminal()
    line = StatusLine(term, wall=lambda: next(clock))
    line(_progress(1, "x+", 0.0))
    line(_progress(2, "y+", 60.0))
    line(_progress(2, "", 120.0))
    line.close()
    out = term.getvalue()
    assert out.count("\n") == 1
    assert out.endswith("\n")
    assert out.count("\r") == 3
    assert "6.0x real time" in out  # 120 cell s in 20 wall s since the first report


def test_a_pipe_gets_a_line_per_report_and_nothing_when_disabled() -> None:
    pipe = io.StringIO()
    line = StatusLine(pipe, wall=lambda: 0.0)
    line(_progress(1, "x+", 0.0))
    line(_progress(2, "x+", 5.0))
    assert pipe.getvalue().count("\n") == 2
    quiet = io.StringIO()
    StatusLine(quiet, enabled=False)(_progress(1, "x+", 0.0))
    assert quiet.getvalue() == ""


def test_events_are_counted_by_kind_and_robot_not_listed() -> None:
    tally = EventTally()
    for k in range(366):
        tally.add(Event(k, f"executor.r{1 + k % 2}", "speed_limit", "push speed capped by Eq. 8"), f"r{1 + k % 2}")
    tally.add(Event(0, "coordinator", "model_violation", "x+ d=0.500 m"), "coordinator")
    # Counted under the identity of the key it came on, whatever its payload's source claims.
    tally.add(Event(0, "executor.r1", "speed_limit", "r2 speaking for r1"), "r2")
    assert tally.counts() == {"speed_limit": 367, "model_violation": 1}
    lines = tally.lines()
    assert len(lines) == 1
    assert lines[0] == "events: speed_limit ×367 (r1 183, r2 184); model_violation ×1 (coordinator 1)"


def test_many_kinds_fold_into_a_few_lines() -> None:
    tally = EventTally()
    for k in range(10):
        for _ in range(10 - k):
            tally.add(Event(0, "sim", f"kind{k}", ""), "sim")
    lines = tally.lines(limit=6)
    assert len(lines) == 3
    assert lines[0].startswith("events: kind0 ×10")
    assert lines[-1] == "        and 10 more of 4 other kinds (all in the log)"
