"""Stop a local Ray instance's processes when the study's driver ends, however it ends (even ``kill -9``).

Run as a script (``python _reaper.py ROOT_PID...``, never imported by the package, so it starts without torch)
by :class:`~torchik.study.backends.RayBackend` right after it started a Ray instance, in a session of its own
(a Ctrl-C in the terminal does not reach it), with a pipe from the driver on its stdin. The roots are the
processes the driver started for Ray (GCS, raylet, monitors); Ray starts the rest (agents, workers) below
them. While the pipe is open, the reaper records every process below the roots every ``_POLL`` seconds.
When the pipe closes (the driver closed it after ``ray.shutdown()``, or the driver died and the kernel
closed it), every recorded process still alive is killed. A process is recorded with its start time, so
a process id reused by the system after a Ray process ended is never touched.

Linux only (it reads ``/proc``); elsewhere it exits at once and Ray's own shutdown is all there is.
"""

from __future__ import annotations

import os
import select
import signal
import sys
import time

_POLL = 0.5


def _stat(pid: int) -> tuple[int, int] | None:
    """``(parent pid, start time)`` of a live process, or None."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read()
    except OSError:
        return None
    fields = stat[stat.rindex(b")") + 2:].split()
    if fields[0] == b"Z":
        return None
    return int(fields[1]), int(fields[19])


def _below(roots: dict[int, int]) -> dict[int, int]:
    """The roots (while they live) and every live process below them: ``pid -> start time``."""
    parents: dict[int, list[int]] = {}
    starts: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            info = _stat(int(entry))
            if info is not None:
                parents.setdefault(info[0], []).append(int(entry))
                starts[int(entry)] = info[1]
    found = {pid: start for pid, start in roots.items() if starts.get(pid) == start}
    todo = list(found)
    while todo:
        for child in parents.get(todo.pop(), []):
            if child not in found and child in starts:
                found[child] = starts[child]
                todo.append(child)
    return found


def main(argv: list[str]) -> int:
    if not os.path.isdir("/proc"):
        return 0
    roots = {}
    for arg in argv:
        info = _stat(int(arg))
        if info is not None:
            roots[int(arg)] = info[1]
    known = dict(roots)
    me = os.getpid()
    while True:
        known.update(_below(roots))
        known.pop(me, None)
        ready, _, _ = select.select([sys.stdin], [], [], _POLL)
        if ready and not os.read(sys.stdin.fileno(), 4096):
            break
    known.update(_below(roots))
    known.pop(me, None)
    for pid, start in known.items():
        if _alive(pid, start):
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
    # Wait (briefly) until they are gone, so whoever waits for this process sees them gone.
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and any(_alive(pid, start) for pid, start in known.items()):
        time.sleep(0.05)
    return 0


def _alive(pid: int, start: int) -> bool:
    info = _stat(pid)
    return info is not None and info[1] == start


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
