"""The user's wall times: the long commands of the README and the docs, one after the other.

Usage::

    .venv/bin/python benchmarks/wall_times.py --work DIR [--jobs world_mini,demo_quick,...]
        [--workers 2] [--write-docs]

Each job runs from a clean folder under ``--work`` (removed first), as a user types it
(``python -m navsafe.cli ...``, this checkout's code), its output in ``WORK/<job>.log``; nothing else
should run on the machine meanwhile. Jobs (default: all but ``ci``, in this order):

=================  ==========================================================================  ======
job                command                                                                     goal
=================  ==========================================================================  ======
``world_mini``     ``navsafe world generate --preset mini --seed 2413``                        240 s
``demo_quick``     ``navsafe demo --quick``                                                    120 s
``demo_full``      ``navsafe demo``                                                            15 min
``reproduce``      ``navsafe centaur reproduce --data-root WORK/world_mini --seeds 1``         20 min
``navtest_world``  ``navsafe world generate --preset navtest --seed 2414``                     -
``navtest_eval``   ``navsafe eval --agent human`` on that world's navtest (caches built)       5 min
``ci``             ``bash .ci/run`` in a fresh ``git clone`` of this checkout's HEAD           12 min
=================  ==========================================================================  ======

Every command gets ``--workers`` (default 2). The seeds are ones nobody tuned on. ``reproduce``
needs ``world_mini`` (run before it, or left in WORK by an earlier run), ``navtest_eval`` needs
``navtest_world``. ``ci`` installs its own ``.venv`` (the clone's first minutes) and needs the
clone's ``../shared``: it is cloned beside this checkout's ``../shared`` as ``WORK/ci/repo``
with a link ``WORK/ci/shared``.

Writes ``WORK/wall_times.json`` (every job: seconds, exit status, load before and after, the
command) and prints a Markdown table; ``--write-docs`` puts it into docs/benchmarks.md between its
``wall_times`` markers, with the date, the machine and the commit.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from docs_report import machine, write_between_markers

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs" / "benchmarks.md"
START, END = "<!-- wall_times:start -->", "<!-- wall_times:end -->"
JOBS = ("world_mini", "demo_quick", "demo_full", "reproduce", "navtest_world", "navtest_eval", "ci")
DEFAULT_JOBS = JOBS[:-1]
GOALS_S = {"world_mini": 240, "demo_quick": 120, "demo_full": 900, "reproduce": 1200, "navtest_eval": 300,
           "ci": 720}
TITLES = {"world_mini": "`navsafe world generate --preset mini`", "demo_quick": "`navsafe demo --quick`",
          "demo_full": "`navsafe demo` (full)", "reproduce": "`navsafe centaur reproduce --seeds 1` (mini world)",
          "navtest_world": "`navsafe world generate --preset navtest`",
          "navtest_eval": "`navsafe eval --agent human`, navtest preset, caches built", "ci": "`.ci/run` (fresh clone)"}


def _load1() -> float:
    return os.getloadavg()[0]


def commands(job: str, work: Path, workers: int, seed_mini: int, seed_navtest: int) -> list[str]:
    """The argv of ``job`` (after ``python -m navsafe.cli``; ``ci`` is a shell command)."""
    w = ["--workers", str(workers)]
    mini, navtest = work / "world_mini", work / "navtest_world"
    return {
        "world_mini": ["world", "generate", "--preset", "mini", "--seed", str(seed_mini), "--out", str(mini), *w],
        "demo_quick": ["demo", "--quick", "--out", str(work / "demo_quick"), *w],
        "demo_full": ["demo", "--out", str(work / "demo_full"), *w],
        "reproduce": ["centaur", "reproduce", "--data-root", str(mini), "--out", str(work / "reproduce"),
                      "--seeds", "1", *w],
        "navtest_world": ["world", "generate", "--preset", "navtest", "--seed", str(seed_navtest), "--out",
                          str(navtest), *w],
        "navtest_eval": ["eval", "--agent", "human", "--data-root", str(navtest), "--filter",
                         str(navtest / "scene_filters" / "navtest.yaml"), "--out", str(work / "navtest_eval"), *w],
    }[job]


def _needs(job: str, work: Path) -> str | None:
    if job == "reproduce" and not (work / "world_mini" / "SYNTHETIC.json").is_file():
        return "needs the world of world_mini (run that job first)"
    if job == "navtest_eval" and not (work / "navtest_world" / "SYNTHETIC.json").is_file():
        return "needs the world of navtest_world (run that job first)"
    if job == "ci" and not (REPO.parent / "shared").is_dir():
        return f"needs {REPO.parent / 'shared'} (the tests read it)"
    return None


def run_job(job: str, work: Path, workers: int, seed_mini: int, seed_navtest: int) -> dict:
    """Run one job from a clean folder; its record (``seconds`` is None where it could not start)."""
    why = _needs(job, work)
    if why:
        return {"job": job, "seconds": None, "rc": None, "note": why}
    log = work / f"{job}.log"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    if job == "ci":
        base = work / "ci"
        shutil.rmtree(base, ignore_errors=True)
        base.mkdir(parents=True)
        (base / "shared").symlink_to(REPO.parent / "shared")
        subprocess.run(["git", "clone", "-q", str(REPO), str(base / "repo")], check=True)
        argv, cwd, shown = ["bash", ".ci/run"], base / "repo", "bash .ci/run"
    else:
        out = work / job
        shutil.rmtree(out, ignore_errors=True)
        argv = [sys.executable, "-m", "navsafe.cli", *commands(job, work, workers, seed_mini, seed_navtest)]
        cwd, shown = work, "navsafe " + " ".join(argv[3:])
        env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    load_before = _load1()
    t0 = time.perf_counter()
    with log.open("w") as fh:
        rc = subprocess.run(argv, cwd=cwd, env=env, stdout=fh, stderr=subprocess.STDOUT).returncode
    seconds = time.perf_counter() - t0
    rec = {"job": job, "seconds": seconds, "rc": rc, "command": shown, "load_before": load_before,
           "load_after": _load1(), "log": str(log)}
    print(f"{job}: {seconds:.0f} s, exit {rc} ({log})", flush=True)
    return rec


def _git() -> str:
    try:
        head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True).stdout.strip()
        return head + (" with uncommitted changes" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _fmt_s(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min ({seconds:.0f} s)"


def table(records: list[dict], meta: dict) -> str:
    lines = [f"Measured {meta['date']} on {meta['machine']}, commit {meta['commit']}, `--workers {meta['workers']}`, "
             "each job from a clean folder, one after the other.", "",
             "| job | wall time | goal | load (1 min) before, after | exit |", "|---|---|---|---|---|"]
    for r in records:
        goal = GOALS_S.get(r["job"])
        goal_s = "report" if goal is None else f"<= {_fmt_s(goal)}"
        if r["seconds"] is None:
            lines.append(f"| {TITLES[r['job']]} | not run: {r['note']} | {goal_s} | | |")
            continue
        met = "" if goal is None or r["rc"] != 0 else (": yes" if r["seconds"] <= goal else ": no")
        lines.append(f"| {TITLES[r['job']]} | {_fmt_s(r['seconds'])} | {goal_s}{met} | "
                     f"{r['load_before']:.2f}, {r['load_after']:.2f} | {r['rc']} |")
    return "\n".join(lines) + "\n"


def write_docs(text: str) -> None:
    write_between_markers(DOCS, START, END, text, "The user's wall times (benchmarks/wall_times.py)")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--work", type=Path, required=True, help="scratch folder (several GB for the full demo)")
    p.add_argument("--jobs", default=",".join(DEFAULT_JOBS), help=f"comma-separated, of {', '.join(JOBS)}")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--seed-mini", type=int, default=2413)
    p.add_argument("--seed-navtest", type=int, default=2414)
    p.add_argument("--write-docs", action="store_true", help="put the table into docs/benchmarks.md")
    a = p.parse_args(argv)
    jobs = [j.strip() for j in a.jobs.split(",") if j.strip()]
    unknown = [j for j in jobs if j not in JOBS]
    if unknown:
        p.error(f"--jobs: unknown {', '.join(unknown)} (jobs: {', '.join(JOBS)})")
    work = a.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    meta = {"date": time.strftime("%Y-%m-%d"), "machine": machine(), "commit": _git(), "workers": a.workers}
    records = []
    for job in jobs:
        records.append(run_job(job, work, a.workers, a.seed_mini, a.seed_navtest))
        (work / "wall_times.json").write_text(json.dumps({"meta": meta, "jobs": records}, indent=1))
    text = table(records, meta)
    print(text)
    if a.write_docs:
        write_docs(text)
        print(f"written into {DOCS}")
    return 0 if all(r["rc"] in (0, None) for r in records) else 1


if __name__ == "__main__":
    sys.exit(main())
