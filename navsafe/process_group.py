"""Child commands that die with the command that started them.

A long job (``navsafe demo``) runs each step as a child process. Killed with ``kill -9``, the
parent cannot stop its children, and a child left running would go on writing the folder that a
resumed job writes too. So each child here:

* runs in its own process group (its own workers with it), which the parent ends, as a whole,
  whenever it stops (an error, Ctrl-C, SIGTERM);
* on Linux, is sent SIGKILL by the kernel when its parent dies (``PR_SET_PDEATHSIG``), however it
  dies;
* is recorded, while it runs, in a small JSON file (``pid``, ``pgid``, the command), so that the
  next run of the job ends whatever of that group is still alive (:func:`stop_leftover`) before it
  writes anything (the grandchildren, which the kernel's signal does not reach).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child between fork and exec
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except Exception:  # noqa: BLE001 - best effort: the record file still lets the next run stop it
            pass


def group_members(pgid: int) -> list[int]:
    """Live processes of process group ``pgid`` (from /proc; empty where there is none)."""
    proc = Path("/proc")
    out = []
    if not proc.is_dir():
        try:
            os.killpg(pgid, 0)
            return [pgid]
        except OSError:
            return []
    for d in proc.iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rfind(")") + 2:].split()  # after "pid (comm) ": state ppid pgrp ...
        if len(fields) > 2 and fields[0] != "Z" and int(fields[2]) == pgid:
            out.append(int(d.name))
    return sorted(out)


def end_group(pgid: int, grace_s: float = 5.0) -> bool:
    """SIGTERM to the group, then SIGKILL to what is left after ``grace_s``; True when it had
    live members."""
    if not group_members(pgid):
        return False
    with contextlib.suppress(OSError):
        os.killpg(pgid, signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    while group_members(pgid) and time.monotonic() < deadline:
        time.sleep(0.05)
    if group_members(pgid):
        with contextlib.suppress(OSError):
            os.killpg(pgid, signal.SIGKILL)
        deadline = time.monotonic() + 2.0
        while group_members(pgid) and time.monotonic() < deadline:
            time.sleep(0.05)
    return True


def stop_leftover(record: Path) -> str | None:
    """End the group a previous run recorded in ``record`` (if any of it is still alive) and
    remove the record; returns what was stopped, for the user, or None."""
    if not record.is_file():
        return None
    try:
        info = json.loads(record.read_text())
        pgid, command = int(info["pgid"]), str(info.get("command", "?"))
    except (OSError, ValueError, KeyError, TypeError):
        record.unlink(missing_ok=True)
        return None
    members = group_members(pgid)
    # the group is ours only if its leader's command line is the recorded one (a pgid can be reused)
    if members and cmdline(pgid) not in (None, info.get("cmdline")):
        members = []
    stopped = end_group(pgid) if members else False
    record.unlink(missing_ok=True)
    return f"{command} (process group {pgid}, {len(members)} process(es))" if stopped else None


def cmdline(pid: int) -> str | None:
    """A process's command line from /proc, arguments joined by spaces; None when it cannot be
    read (no /proc, the process gone, a zombie)."""
    try:
        text = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode("utf-8", "replace").strip()
    except OSError:
        return None
    return text or None  # a zombie (dead, not yet reaped) has no command line


@contextlib.contextmanager
def child_group(argv: Sequence[str], record: Path, label: str, **popen: object) -> Iterator[subprocess.Popen]:
    """``subprocess.Popen(argv, **popen)`` in its own process group, recorded in ``record`` while
    it runs; the whole group is ended when the block is left before the child has exited."""
    proc = subprocess.Popen(list(argv), start_new_session=True, preexec_fn=_die_with_parent, **popen)  # noqa: PLW1509
    tmp = record.with_name(record.name + ".tmp")
    tmp.write_text(json.dumps({"pid": proc.pid, "pgid": proc.pid, "command": label,
                               "cmdline": " ".join(map(str, argv)), "parent": os.getpid()}))
    tmp.replace(record)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            end_group(proc.pid)
            with contextlib.suppress(Exception):
                proc.wait(timeout=5)
        elif group_members(proc.pid):  # the child is done but left workers behind
            end_group(proc.pid)
        record.unlink(missing_ok=True)
