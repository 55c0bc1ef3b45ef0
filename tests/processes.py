"""The processes a command started, through ``/proc`` (Linux; psutil is not a dependency): for the
tests that kill or interrupt a run and check that it leaves no process behind."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

needs_proc = pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="finds processes through /proc (Linux)")


def _stat(pid: int) -> tuple[int, str, int] | None:
    """``(parent pid, state, start time)`` of a process, or ``None`` when it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()  # after "pid (comm) "
    return int(fields[1]), fields[0], int(fields[19])


def descendants(pid: int) -> dict[int, int]:
    """The processes below ``pid`` (children, theirs, ...) with their start times."""
    table = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and (stat := _stat(int(entry.name))) is not None:
            table[int(entry.name)] = stat
    found, frontier = {}, [pid]
    while frontier:
        parent = frontier.pop()
        for child, (ppid, _, start) in table.items():
            if ppid == parent and child not in found:
                found[child] = start
                frontier.append(child)
    return found


def alive(processes: dict[int, int]) -> list[int]:
    """Those of ``processes`` still running (the same start time: not a reused pid; zombies count as gone)."""
    return [pid for pid, start in processes.items() if (s := _stat(pid)) is not None and s[2] == start and s[1] != "Z"]


def running(pids: list[int]) -> dict[int, int]:
    """Those of ``pids`` running now, with their start times (for :func:`alive`)."""
    return {pid: stat[2] for pid in pids if (stat := _stat(pid)) is not None}


def command_lines(processes: dict[int, int]) -> list[str]:
    """The command lines of ``processes`` (a Ray worker's is ``ray::FUNCTION`` while it runs that task)."""
    lines = []
    for pid in processes:
        try:
            lines.append(Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"))
        except OSError:
            continue
    return lines


def assert_all_gone(processes: dict[int, int], grace: float = 20.0) -> None:
    """Assert that none of ``processes`` survives ``grace`` seconds (generous: a leaked process never
    ends, a slow one under a loaded machine does)."""
    deadline = time.monotonic() + grace
    while alive(processes) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = alive(processes)
    assert not left, f"processes left behind: {left} {command_lines(dict.fromkeys(left, 0))}"
