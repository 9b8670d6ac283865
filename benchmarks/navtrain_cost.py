"""What a real navtrain costs: caches, targets and training timed on a sample, extrapolated.

Usage::

    .venv/bin/python benchmarks/navtrain_cost.py --world W [--tokens 240] [--work DIR] [--ray]

On a sample of the world's filtered navtrain tokens (seeded), through the commands a user runs
(each its own process, as users run them; the start-up of each command is timed apart and left
out of the per-token figure):

1. ``navsafe pdms cache`` (one worker): metric caches with PDM-Closed;
2. ``navsafe centaur targets`` (one worker): PDMS of the 8192-trajectory vocabulary;
3. ``navsafe centaur train --model hydra --preset mini --epochs 2 --threads 1``: the features of
   the sample (built once per token) and two epochs; per token-epoch from the second epoch's log.

Then core-hours for NAVSIM's navtrain (103,288 tokens) and the mini preset's 12 epochs, and with
``--ray`` the same cache and targets commands on a local Ray instance of 2 CPUs (``--backend
ray``) beside ``--backend process --workers 2``, in tokens per second. The table is printed and
written to ``WORK/navtrain_cost.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path

NAVTRAIN_TOKENS = 103_288  # NAVSIM's navtrain (the navsim v1.1 split)
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def navsafe(*args: str, env: dict | None = None) -> tuple[float, str]:
    """Run ``navsafe ARGS`` and return (wall seconds, output)."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "navsafe", *args], capture_output=True, text=True, env=env)
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"navsafe {' '.join(args)} failed ({proc.returncode}):\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
    return dt, proc.stdout + proc.stderr


def sample_filter(world: Path, n: int, seed: int, out: Path) -> list[str]:
    import yaml

    from navsafe.data.scene_filter import read_scene_filter

    sf = read_scene_filter(world / "scene_filters" / "navtrain.yaml")
    tokens = sorted(sf.tokens or ())
    random.Random(seed).shuffle(tokens)
    pick = tokens[:n]
    base = yaml.safe_load((world / "scene_filters" / "navtrain.yaml").read_text())
    base["tokens"] = pick
    base["log_names"] = None
    out.write_text(yaml.safe_dump(base))
    return pick


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--world", type=Path, required=True, help="an embedded world (e.g. the mini preset)")
    ap.add_argument("--tokens", type=int, default=240)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--work", type=Path, default=Path("/tmp/navsafe-navtrain-cost"))
    ap.add_argument("--ray", action="store_true", help="also time --backend ray (local, 2 CPUs) against 2 processes")
    a = ap.parse_args()
    work = a.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    w = str(a.world.resolve())
    env = dict(os.environ, **{v: "1" for v in THREAD_VARS})
    one = work / "one.yaml"
    sample = work / "sample.yaml"
    tokens = sample_filter(a.world, a.tokens, a.seed, sample)
    sample_filter(a.world, 1, a.seed + 1, one)
    n = len(tokens)
    rows: dict[str, dict] = {}

    def timed(name: str, args_for) -> None:
        import shutil

        for sub in ("one", "all"):
            shutil.rmtree(work / f"{name}_{sub}", ignore_errors=True)
        t_one, _ = navsafe(*args_for(one, work / f"{name}_one"), env=env)
        t_all, _ = navsafe(*args_for(sample, work / f"{name}_all"), env=env)
        per = (t_all - t_one) / max(n - 1, 1)
        rows[name] = {"sample_s": t_all, "startup_s": t_one, "per_token_s": per,
                      "navtrain_core_h": per * NAVTRAIN_TOKENS / 3600}
        print(f"{name}: {n} tokens in {t_all:.1f} s (one token: {t_one:.1f} s) -> {per * 1e3:.1f} ms per token",
              flush=True)

    timed("metric caches", lambda f, out: ["pdms", "cache", "--data-root", w, "--split", "trainval", "--filter",
                                            str(f), "--cache", str(out), "--workers", "1"])
    cache = work / "metric caches_all"
    timed("targets", lambda f, out: ["centaur", "targets", "--data-root", w, "--split", "trainval", "--filter",
                                     str(f), "--vocab", "hydra_mdp_8192", "--out", str(out), "--workers", "1",
                                     "--cache", str(cache)])
    # training: two epochs; the second epoch's time from the log (the first also builds features)
    import shutil

    shutil.rmtree(work / "train", ignore_errors=True)
    t_train, log = navsafe("centaur", "train", "--model", "hydra", "--data-root", w, "--split", "trainval", "--filter",
                           str(sample), "--targets", str(work / "targets_all"), "--preset", "mini", "--epochs", "2",
                           "--threads", "1", "--workers", "1", "--out", str(work / "train"), env=env)
    (work / "train.log").write_text(log)
    timing = json.loads((work / "train" / "config.json").read_text())["timing_s"]
    epoch_s = [float(x) for x in timing["epochs"]]
    per_epoch = epoch_s[-1] / n if epoch_s else float("nan")
    rows["training (hydra, mini preset, per epoch)"] = {
        "sample_s": t_train, "startup_s": float("nan"), "per_token_s": per_epoch,
        "navtrain_core_h": per_epoch * NAVTRAIN_TOKENS * 12 / 3600}
    print(f"training: {t_train:.1f} s for 2 epochs (features {timing['features']:.1f} s, epochs "
          f"{', '.join(f'{x:.1f}' for x in epoch_s)} s)", flush=True)

    ray_rows = []
    if a.ray:
        for backend in ("process", "ray"):
            for name, args_for in (
                    ("metric caches", lambda out: ["pdms", "cache", "--data-root", w, "--split", "trainval", "--filter",
                                                   str(sample), "--cache", str(out)]),
                    ("targets", lambda out: ["centaur", "targets", "--data-root", w, "--split", "trainval", "--filter",
                                             str(sample), "--vocab", "hydra_mdp_8192", "--out", str(out),
                                             "--cache", str(cache)])):
                out = work / f"{backend}_{name.replace(' ', '_')}"
                shutil.rmtree(out, ignore_errors=True)
                extra = ["--backend", backend, "--workers", "2"]
                renv = {k: v for k, v in env.items() if k != "RAY_ADDRESS"}
                t, _ = navsafe(*args_for(out), *extra, env=renv)
                ray_rows.append((name, backend, t, n / t))
                print(f"{name} --backend {backend} --workers 2: {t:.1f} s, {n / t:.1f} tokens/s", flush=True)

    lines = [f"Sample: {n} filtered navtrain tokens of {a.world} (seed {a.seed}); one worker, BLAS and torch "
             "threads 1; per token = (sample run - one-token run) / (tokens - 1), so each command's start-up is "
             "left out.", "",
             "| work | sample run | one-token run | per token | navtrain (103,288 tokens) |", "|---|---|---|---|---|"]
    for name, r in rows.items():
        unit = "per token-epoch" if name.startswith("training") else "per token"
        total = (f"{r['navtrain_core_h']:.1f} core-hours" + (" (12 epochs)" if name.startswith("training") else ""))
        one_s = "-" if r["startup_s"] != r["startup_s"] else f"{r['startup_s']:.1f} s"
        lines.append(f"| {name} | {r['sample_s']:.1f} s | {one_s} | {1e3 * r['per_token_s']:.1f} ms {unit} | {total} |")
    if ray_rows:
        lines += ["", "| work | backend (2 workers / CPUs) | wall | tokens/s |", "|---|---|---|---|"]
        lines += [f"| {name} | {b} | {t:.1f} s | {r:.1f} |" for name, b, t, r in ray_rows]
    text = "\n".join(lines) + "\n"
    (work / "navtrain_cost.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
