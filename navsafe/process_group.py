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

A child is a new program (:func:`child_group`) or a fork of the parent running a Python callable
(:func:`forked_group`): the fork starts with every module the parent has imported, so a
``navsafe`` command costs no interpreter start and no imports (torch alone is about 2.5 s).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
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
    with _recorded(proc, record, {"command": label, "cmdline": " ".join(map(str, argv))}):
        yield proc


@contextlib.contextmanager
def _recorded(child, record: Path, info: dict) -> Iterator[None]:
    """``record`` names ``child`` (a ``Popen`` or :class:`ForkedChild`, leader of its group) while
    the block runs; on leaving, the group is ended if the child still runs or left workers behind."""
    tmp = record.with_name(record.name + ".tmp")
    tmp.write_text(json.dumps({"pid": child.pid, "pgid": child.pid, **info, "parent": os.getpid()}))
    tmp.replace(record)
    try:
        yield
    finally:
        if child.poll() is None:
            end_group(child.pid)
            with contextlib.suppress(Exception):
                child.wait(timeout=5)
        elif group_members(child.pid):  # the child is done but left workers behind
            end_group(child.pid)
        record.unlink(missing_ok=True)


def can_fork() -> bool:
    """Whether :func:`forked_group` may be used here: a POSIX ``fork`` and no other thread (a
    thread holding a lock at the fork would leave that lock held forever in the child)."""
    return hasattr(os, "fork") and threading.active_count() == 1


class ForkedChild:
    """The parent's handle on a :func:`forked_group` child: ``pid``, ``stdout`` (text, line by line,
    the child's stdout and stderr together), ``poll()`` and ``wait()`` as a ``Popen``'s."""

    def __init__(self, pid: int, read_fd: int) -> None:
        self.pid = pid
        self.stdout = io.TextIOWrapper(io.FileIO(read_fd, "r"), encoding="utf-8", errors="replace")
        self.returncode: int | None = None

    def _set(self, status: int) -> int:
        self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def poll(self) -> int | None:
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self._set(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(str(self.pid), timeout or 0.0)
            time.sleep(0.02)
        return self.returncode  # type: ignore[return-value]


def _run_forked(run: Callable[[], int | None], write_fd: int, read_fd: int, env: dict[str, str]) -> None:
    """The child's side of :func:`forked_group`; never returns."""
    code = 1
    try:
        os.setpgid(0, 0)  # its own process group (the parent sets it too: whichever comes first)
        _die_with_parent()
        signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the parent's handlers
        signal.signal(signal.SIGINT, signal.default_int_handler)
        os.close(read_fd)
        os.dup2(write_fd, 1)
        os.dup2(write_fd, 2)
        os.close(write_fd)
        os.environ.clear()
        os.environ.update(env)
        sys.stdout = io.TextIOWrapper(io.FileIO(1, "w", closefd=False), encoding="utf-8", line_buffering=True)
        sys.stderr = io.TextIOWrapper(io.FileIO(2, "w", closefd=False), encoding="utf-8", line_buffering=True)
        try:
            result = run()
            code = 0 if result is None else int(result)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            if exc.code is not None and not isinstance(exc.code, int):
                print(exc.code, file=sys.stderr)
        except BaseException:  # noqa: BLE001 - the child reports whatever ended it, then exits
            traceback.print_exc()
            code = 1
    finally:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code)


@contextlib.contextmanager
def forked_group(run: Callable[[], int | None], record: Path, label: str,
                 env: dict[str, str] | None = None) -> Iterator[ForkedChild]:
    """:func:`child_group` for a Python callable: ``run()`` in a forked child (which inherits the
    modules this process has imported: no interpreter start-up, no imports), in its own process
    group, dying with this process, recorded in ``record`` while it runs; its stdout and stderr
    come back through ``ForkedChild.stdout``, its exit status is ``run()``'s return (or its
    ``SystemExit``; 1 after an exception, whose traceback it prints). Use only where
    :func:`can_fork`."""
    if not can_fork():
        raise RuntimeError("forked_group: fork is unsafe here (another thread runs, or no fork)")
    env = dict(os.environ if env is None else env)
    for stream in (sys.stdout, sys.stderr):  # nothing buffered here is written twice
        with contextlib.suppress(Exception):
            stream.flush()
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:
        _run_forked(run, write_fd, read_fd, env)
    os.close(write_fd)
    with contextlib.suppress(OSError):  # so that the group exists before the record names it
        os.setpgid(pid, pid)
    child = ForkedChild(pid, read_fd)
    # the group's leader has this process's command line (a fork does not exec)
    try:
        with _recorded(child, record, {"command": label, "cmdline": cmdline(os.getpid()), "forked": True}):
            yield child
    finally:
        with contextlib.suppress(Exception):
            child.stdout.close()
