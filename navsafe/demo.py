"""``navsafe demo --out demo/``: the whole loop on the embedded world, one command, resumable.

The demo is a script of the same commands a user types (``navsafe world generate``, ``navsafe
eval``, ``navsafe centaur ...``, ``navsafe curate ...``, ``navsafe leaderboard ...``), each run as
its own process (``python -m navsafe.cli ...``): navsafe itself imports none of the plugin
packages, and every step is exactly reproducible by hand (``OUT/commands.sh`` lists them).

- **Resumable.** ``OUT/demo.json`` journals each finished step (command, seconds, finish time);
  running the same command again skips finished steps, and a step killed half-way resumes through
  its own command's resume (eval runs, targets, training and the label queue all resume).
  A folder of a demo with other settings is refused.
- **Progress.** One line per step (``[i/N] title``) and the step's own progress lines, also in
  ``OUT/logs/NN_<step>.log``; the output goes to a log as well as to a terminal.
- **Budget.** The full demo trains on a sample of ``--train-tokens`` navtrain tokens (default
  1000, of the mini world's 4,622) so it fits about 30 minutes on 2 cores; ``--quick`` uses the
  ``quick`` world preset and the ``tiny`` training preset and scores the light agents in-process
  (a worker pool costs more than it saves on ~150 test tokens; about 5 minutes). Both say so in
  the index page: these models are small and briefly trained; the numbers show the machinery,
  not the paper's results (``navsafe centaur reproduce`` is the long run).
"""

from __future__ import annotations

import dataclasses
import html
import json
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from navsafe.process_group import can_fork, child_group, forked_group, stop_leftover

JOURNAL = "demo.json"
FORMAT = 1


class DemoError(RuntimeError):
    """A demo step that failed (the message names the step, its command and its log)."""


@dataclass(frozen=True)
class DemoConfig:
    """What one demo runs."""

    out: str
    workers: int = 2
    quick: bool = False
    seed: int = 0
    train_tokens: int = 1000
    top: int = 150  # frames queued for labelling

    @property
    def world_preset(self) -> str:
        return "quick" if self.quick else "mini"

    @property
    def train_preset(self) -> str:
        return "shipped" if self.quick else "mini"

    def identity(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("out")
        d.pop("workers")  # results do not depend on it
        if self.quick:
            d["planners"] = "shipped checkpoints"  # a quick demo of before (trained for seconds) is not resumed
        return d


@dataclass
class Step:
    key: str
    title: str
    argv: list[str] | None = None  # a navsafe command (without the leading "navsafe")
    func: Callable[[], str | None] | None = None  # in-process work; returns a note
    note_after: Callable[[], str | None] | None = None  # after argv succeeded: a note on what it did
    notes: list[str] = field(default_factory=list)


def _paths(out: Path) -> dict[str, Path]:
    from navsafe.data.root import DataRoot

    world = DataRoot(out / "world")
    w = world.path
    return {"world": w, "test_filter": world.filter_path("navtest"),
            "train_filter": world.filter_path("navtrain"), "train_sample": out / "filters" / "navtrain_sample.yaml",
            "runs": out / "runs", "targets": out / "targets", "models": out / "models", "cur": out / "curation",
            "split": out / "split", "board": out / "board", "report": out / "report"}


def plan(cfg: DemoConfig) -> list[Step]:
    """The demo's steps, in order."""
    out = Path(cfg.out)
    p = _paths(out)
    w, tf, n = str(p["world"]), str(p["test_filter"]), str(cfg.workers)
    ev = ["eval", "--data-root", w, "--filter", tf]

    def ev_workers(agent: str) -> list[str]:
        # The quick world's ~150 test tokens take a few seconds to score with a light agent: a
        # worker pool's start-up (each spawned worker imports torch and scipy, ~5 s on 2 cores)
        # costs more than it saves. PDM-Closed and the TTT planners are heavy enough for it.
        light = cfg.quick and agent in ("human", "constant_velocity", "ego_status_mlp", "hydra", "hydra_fallback")
        return ["--workers", "1" if light else n]
    steps = [Step("world", f"generate the '{cfg.world_preset}' world (NAVSIM formats, NAVSIM's split filtering)",
                  ["world", "generate", "--preset", cfg.world_preset, "--out", w, "--seed", str(cfg.seed),
                   "--workers", n, "--overwrite"])]
    for agent in ("human", "constant_velocity", "pdm_closed"):
        steps.append(Step(f"eval_{agent}", f"evaluate {agent} on the filtered navtest",
                          [*ev, *ev_workers(agent), "--agent", agent, "--out", str(p["runs"] / agent)]))
    hydra, ego = p["models"] / "hydra-s0", p["models"] / "ego-s0"
    steps.append(Step("train_sample", f"sample {cfg.train_tokens} filtered navtrain tokens for targets and "
                      "training", func=lambda: _train_sample(p, cfg)))
    steps.append(Step("targets", "PDMS targets of the 8192-trajectory vocabulary (the sampled train tokens)",
                      ["centaur", "targets", "--data-root", w, "--split", "trainval", "--filter",
                       str(p["train_sample"]), "--vocab", "hydra_mdp_8192", "--out", str(p["targets"]),
                       "--workers", n]))
    if cfg.quick:  # planners that plan: the checkpoints shipped with navsafe (trained on the mini world)
        for key, name, folder in (("pretrained_hydra", "hydra-mini", hydra), ("pretrained_ego", "ego-mini", ego)):
            steps.append(Step(key, f"the shipped checkpoint {name} (trained on the mini world of seed 84)",
                              ["centaur", "pretrained", name, "--out", str(folder)]))
    else:
        common = ["--data-root", w, "--filter", str(p["train_sample"]), "--seed", str(cfg.seed), "--preset",
                  cfg.train_preset, "--workers", n]
        steps.append(Step("train_hydra", f"train the Hydra-style scorer ('{cfg.train_preset}' preset)",
                          ["centaur", "train", "--model", "hydra", *common, "--targets", str(p["targets"]), "--out",
                           str(hydra)]))
        steps.append(Step("train_ego", "train the Ego Status MLP",
                          ["centaur", "train", "--model", "ego_status_mlp", *common, "--out", str(ego)]))
    def ck(agent: str) -> list[str]:
        # one torch thread per worker; a planner run in one process (quick) gets the cores as threads
        threads = n if ev_workers(agent)[1] == "1" else "1"
        # the TTT planners skip the extra pass under theta that records whether TTT changed the
        # choice (about 40 % of their time): the index page compares with the Hydra run's choices
        base = ["--agent-arg", "record_base=false"] if agent in ("centaur", "hydra_se") else []
        # the fallback layer reads Hydra's choices and Cluster Entropy from the Hydra run instead of
        # running the model again: the same trajectories (reproduce's fallback rows do the same)
        if agent == "hydra_fallback":
            base = ["--agent-arg", f"replay={p['runs'] / 'hydra'}"]
        return ["--agent-arg", f"checkpoint={hydra}", "--agent-arg", f"threads={threads}", *base]
    for agent, title in (("hydra", "Hydra (base)"), ("centaur", "Centaur (TTT, Cluster Entropy)"),
                         ("hydra_se", "Hydra-SE (TTT, Semantic Entropy)"),
                         ("hydra_fallback", "the fallback layer (Cluster Entropy)")):
        steps.append(Step(f"eval_{agent}", f"evaluate {title}",
                          [*ev, *ev_workers(agent), "--agent", agent, *ck(agent), "--out", str(p["runs"] / agent)]))
    steps.append(Step("eval_ego_status_mlp", "evaluate the Ego Status MLP",
                      [*ev, *ev_workers("ego_status_mlp"), "--agent", "ego_status_mlp", "--agent-arg", f"checkpoint={ego}",
                       "--out", str(p["runs"] / "ego_status_mlp")]))
    db = str(p["cur"] / "queue.db")
    steps += [
        Step("rank", "rank clips by the planners' PDMS (Hydra, Ego Status MLP)",
             ["curate", "rank", "--data-root", w, "--filter", tf, "--runs", str(p["runs"] / "hydra"),
              str(p["runs"] / "ego_status_mlp"), "--out", str(p["cur"])]),
        Step("queue", f"queue the {cfg.top} weakest frames for labelling",
             ["curate", "queue", "--db", db, "--from", str(p["cur"] / "ranking.parquet"), "--top", str(cfg.top)]),
        Step("label", "two simulated curators label and verify each other (labels marked simulated)",
             ["curate", "simulate", "--db", db, "--data-root", w, "--curators", "2", "--seed", str(cfg.seed)]),
        Step("embed", "CLIP embeddings of the test frames",
             ["curate", "embed", "--data-root", w, "--filter", tf, "--model", "ViT-B-32", "--random-if-missing",
              "--out", str(p["cur"] / "embeddings")],
             note_after=lambda: _embed_note(p["cur"] / "embeddings")),
        Step("cluster", "cluster the frames, is the split in the periphery? (Fig. 3)",
             ["curate", "cluster", "--embeddings", str(p["cur"] / "embeddings"), "--out", str(p["cur"] / "clusters")]),
        Step("export", "export the curated split (scene filter, categories, datasheet)",
             ["curate", "export", "--db", db, "--out", str(p["split"])]),
    ]
    board = str(p["board"])
    names = ("human", "constant_velocity", "pdm_closed", "ego_status_mlp", "hydra", "centaur", "hydra_se",
             "hydra_fallback")
    steps.append(Step("submit", f"put the {len(names)} runs on the leaderboard (each re-scored; all or none)",
                      ["leaderboard", "submit-runs", *(f"{name}={p['runs'] / name}" for name in names),
                       "--board", board, "--data-root", w, "--filter", tf, "--workers", str(cfg.workers)]))
    steps.append(Step("report", "leaderboard report (Markdown, CSV, HTML with plots)",
                      ["leaderboard", "report", "--board", board, "--out", str(p["report"]), "--format", "md,csv,html",
                       "--gallery", "1", "--workers", str(cfg.workers)]))
    steps.append(Step("index", "the index page linking it all", func=lambda: str(write_index(cfg))))
    return steps


RANDOM_CLIP_NOTE = ("no CLIP weights on this machine: the embeddings come from a small randomly initialised open_clip "
                    "model (navsafe-tiny-test); with internet access or --checkpoint the real ViT-B-32 is used. "
                    "Random features cannot show the paper's periphery result.")


def _embed_note(folder: Path) -> str | None:
    """The embed step's note: said when ``--random-if-missing`` fell back to random weights."""
    manifest = json.loads((folder / "manifest.json").read_text())
    return RANDOM_CLIP_NOTE if manifest.get("random_weights") else None


def _train_sample(p: dict[str, Path], cfg: DemoConfig) -> str:
    """A seeded sample of the filtered navtrain tokens as a scene filter (the train split only)."""
    import numpy as np

    from navsafe.data.loader import SceneLoader
    from navsafe.data.scene_filter import read_scene_filter, write_scene_filter

    sf = read_scene_filter(p["train_filter"])
    tokens = SceneLoader(p["world"], "trainval", sf).tokens()
    k = min(cfg.train_tokens, len(tokens))
    pick = sorted(np.random.default_rng(cfg.seed).choice(tokens, k, replace=False).tolist())
    p["train_sample"].parent.mkdir(parents=True, exist_ok=True)
    write_scene_filter(p["train_sample"], dataclasses.replace(sf, tokens=tuple(pick)))
    return f"{k} of {len(tokens)} filtered navtrain tokens"


# ------------------------------------------------------------------------------ running
def _journal(out: Path) -> dict:
    path = out / JOURNAL
    return json.loads(path.read_text()) if path.is_file() else {}


def _write_journal(out: Path, journal: dict) -> None:
    tmp = out / f".{JOURNAL}.tmp"
    tmp.write_text(json.dumps(journal, indent=1))
    tmp.replace(out / JOURNAL)


def _exit_on_sigterm(signum: int, frame: object) -> None:
    raise SystemExit(128 + signum)  # unwinds through child_group, which ends the step's group


def _command_line(argv: list[str]) -> str:
    return "navsafe " + " ".join(shlex.quote(a) for a in argv)


#: the step running now (its process group), so that a demo resumed after ``kill -9`` ends it first
RUNNING = ".running.json"


#: imported once by the demo before its first step, so that every forked step starts with them
#: (each is 0.5-3 s of a fresh interpreter's start: torch alone about 2.5 s on the 2-core VM)
PRELOAD = ("numpy", "pandas", "pyarrow.parquet", "shapely", "scipy.spatial", "PIL.Image", "torch", "typer",
           "matplotlib.pyplot", "navsafe.cli", "navsafe.evaluate.run", "navsafe.pdms.api", "navsafe.world.generate",
           "navsafe.agents", "centaur.agents", "centaur.hydra", "centaur.targets", "leaderboard.report")


def _preload() -> None:
    """Import :data:`PRELOAD` (what cannot be imported is left to the step, which says why)."""
    import importlib

    if "matplotlib" not in sys.modules:
        os.environ.setdefault("MPLBACKEND", "Agg")
    for name in PRELOAD:
        try:
            importlib.import_module(name)
        except Exception:  # noqa: BLE001 - an optional part missing: the step that needs it reports it
            pass


def _cli_main(argv: list[str]) -> int:
    """``navsafe ARGV`` in this (forked) process, as ``python -m navsafe.cli ARGV`` runs it."""
    from navsafe.cli import build_app

    sys.argv = ["navsafe", *argv]
    build_app()(prog_name="navsafe", args=list(argv))
    return 0


def _run_command(argv: list[str], log_path: Path, echo: Callable[[str], None],
                 program: Sequence[str] | None = None) -> tuple[int, list[str]]:
    """Run ``navsafe ARGV`` (or ``program + ARGV``) in its own process group, which ends with the
    demo (:mod:`navsafe.process_group`); every output line to the log and to ``echo``. Where it is
    safe (:func:`~navsafe.process_group.can_fork`) ``navsafe ARGV`` runs in a fork of the demo,
    which has imported :data:`PRELOAD` already; else in a new ``python -m navsafe.cli``."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "COLUMNS": os.environ.get("COLUMNS", "120")}
    tail: list[str] = []
    cmd = [*(program or (sys.executable, "-m", "navsafe.cli")), *argv]
    record, label = log_path.parent.parent / RUNNING, _command_line(argv)
    if program is None and can_fork():
        _preload()
        group = forked_group(lambda: _cli_main(argv), record, label, env=env)
    else:
        group = child_group(cmd, record, label, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=env, bufsize=1)
    with log_path.open("a") as log:
        log.write(f"$ {_command_line(argv)}\n")
        with group as proc:
            assert proc.stdout is not None
            for line in proc.stdout:
                log.write(line)
                log.flush()
                echo("    " + line.rstrip("\n"))
                tail = (tail + [line.rstrip("\n")])[-15:]
            rc = proc.wait()
    return rc, tail


def run_demo(cfg: DemoConfig, echo: Callable[[str], None] = print) -> Path:
    """Run (or resume) the demo; returns the index page. SIGTERM, like Ctrl-C, ends the running
    step's whole process group before the demo exits."""
    if threading.current_thread() is not threading.main_thread():
        return _run_demo(cfg, echo)
    before = signal.signal(signal.SIGTERM, _exit_on_sigterm)
    try:
        return _run_demo(cfg, echo)
    finally:
        signal.signal(signal.SIGTERM, before)


def _run_demo(cfg: DemoConfig, echo: Callable[[str], None]) -> Path:
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    journal = _journal(out)
    if journal and journal.get("config") != cfg.identity():
        raise DemoError(f"{out}: holds a demo with other settings ({journal.get('config')}); use a new --out")
    left = stop_leftover(out / RUNNING)  # a step of a demo killed before it could end it
    if left:
        echo(f"stopped a step still running from an earlier demo in {out}: {left}")
    journal.setdefault("format", FORMAT)
    journal["config"] = cfg.identity()
    journal.setdefault("steps", {})
    journal.setdefault("started", time.strftime("%Y-%m-%d %H:%M:%S"))
    _write_journal(out, journal)
    (out / "logs").mkdir(exist_ok=True)
    steps = plan(cfg)
    t_all = time.perf_counter()
    for i, step in enumerate(steps, start=1):
        done = journal["steps"].get(step.key)
        head = f"[{i}/{len(steps)}] {step.title}"
        if done and done.get("finished"):
            echo(f"{head}: done before ({done['seconds']:.0f} s), skipped")
            continue
        echo(f"{head} ...")
        log_path = out / "logs" / f"{i:02d}_{step.key}.log"
        t0 = time.perf_counter()
        note = None
        command = None
        if step.func is not None:
            note = step.func()
        else:
            command = step.argv
            rc, tail = _run_command(step.argv, log_path, echo)
            if rc != 0:
                raise DemoError(f"step {i}/{len(steps)} '{step.key}' failed (exit {rc}): {_command_line(command)}\n"
                                f"log: {log_path}\n" + "\n".join(tail[-8:]) +
                                "\nfix the cause and run the same `navsafe demo` again: finished steps are kept")
            if step.note_after is not None:
                note = step.note_after()
        seconds = time.perf_counter() - t0
        journal["steps"][step.key] = {"title": step.title, "command": None if command is None else _command_line(command),
                                      "seconds": seconds, "note": note, "log": str(log_path.relative_to(out)),
                                      "finished": time.strftime("%Y-%m-%d %H:%M:%S")}
        _write_journal(out, journal)
        echo(f"{head}: {seconds:.0f} s" + (f" ({note})" if note and step.key != "index" else ""))
    journal["seconds_this_call"] = time.perf_counter() - t_all
    _write_journal(out, journal)
    (out / "commands.sh").write_text(
        "#!/usr/bin/env bash\n# every command `navsafe demo` ran, in order (the in-process steps as comments)\nset -e\n"
        + "\n".join(s["command"] or f"# {s['title']}" for s in journal["steps"].values()) + "\n")
    write_index(cfg)  # again: with every step's time
    return out / "index.html"


# ------------------------------------------------------------------------------ the index page
PLANNERS = ("human", "pdm_closed", "centaur", "hydra_se", "hydra", "hydra_fallback", "ego_status_mlp",
            "constant_velocity")
PICTURES = (("report/plots/pdms_by_category.png", "PDMS per category (the leaderboard)"),
            ("curation/clusters/fig3.png", "CLIP clusters of the test frames, the curated split marked"),
            ("models/hydra-s0/loss_curve.png", "hydra's training loss"))


def _ttt_changes(out: Path) -> list[str]:
    """How many of Centaur's choices TTT changed (its choice against the Hydra run's, of the same
    checkpoint; or the ``ttt_changed_choice`` a run with ``record_base`` records), and where: per
    category, with the PDMS before (Hydra's run) and after."""
    import pandas as pd

    path, base_path = out / "runs" / "centaur" / "results.parquet", out / "runs" / "hydra" / "results.parquet"
    if not path.is_file():
        return []
    r = pd.read_parquet(path).set_index("token")
    base = pd.read_parquet(base_path).set_index("token") if base_path.is_file() else None
    if base is not None and "agent_choice" in r and "agent_choice" in base:
        changed = (r["agent_choice"] != base["agent_choice"].reindex(r.index)) & r["agent_choice"].notna()
    elif "agent_ttt_changed_choice" in r:
        changed = r["agent_ttt_changed_choice"] == 1.0
    else:
        return []
    from navsafe.categories import normalise
    from navsafe.data.root import DataRoot

    truth = DataRoot(out / "world").token_categories() if (out / "world").is_dir() else None
    cats = pd.Series([normalise((truth or {}).get(t)) for t in r.index], index=r.index)
    lines = [f"<h2>What test-time training changed</h2><p>Centaur's one TTT step changed the chosen trajectory on "
             f"<strong>{int(changed.sum())} of {len(r)}</strong> tokens.</p>",
             "<table><tr><th>category</th><th>tokens</th><th>choice changed</th><th>PDMS of Hydra there</th>"
             "<th>PDMS of Centaur there</th></tr>"]
    for cat in sorted(cats.unique(), key=lambda c: (c == "ordinary", c)):
        idx = cats.index[cats == cat]
        moved = idx[changed.reindex(idx).to_numpy()]
        after = r.loc[moved, "pdms"].where(r.loc[moved, "valid"], 0.0).fillna(0.0)
        before = (base.reindex(moved)["pdms"].where(base.reindex(moved)["valid"], 0.0).fillna(0.0)
                  if base is not None else None)
        fmt = (lambda s: f"{100 * s.mean():.1f}" if s is not None and len(s) else "-")
        lines.append(f"<tr><td>{html.escape(str(cat))}</td><td>{len(idx)}</td><td>{len(moved)}</td>"
                     f"<td>{fmt(before)}</td><td>{fmt(after)}</td></tr>")
    lines.append("</table>")
    return lines


def _glance(out: Path) -> list[str]:
    """A table of every finished run (overall and category PDMS) and the main pictures, inline."""
    import pandas as pd

    rows = []
    for name in PLANNERS:
        path = out / "runs" / name / "results.parquet"
        if not path.is_file():
            continue
        r = pd.read_parquet(path)
        pdms = r["pdms"].where(r["valid"], 0.0).fillna(0.0)
        rows.append((name, 100 * pdms.mean(), len(r), int((~r["valid"]).sum())))
    if not rows:
        return []
    lines = ["<h2>At a glance</h2><table><tr><th>planner</th><th>PDMS (filtered navtest)</th><th>tokens</th>"
             "<th>invalid</th></tr>"]
    lines += [f"<tr><td>{html.escape(n)}</td><td>{p:.1f}</td><td>{k}</td><td>{bad}</td></tr>" for n, p, k, bad in rows]
    lines.append("</table><p>Mean of the per-token PDMS x 100, invalid tokens scored 0; per category in each run's "
                 "categories.md and in the leaderboard.</p>")
    for rel, caption in PICTURES:
        if (out / rel).is_file():
            lines.append(f'<figure><a href="{html.escape(rel)}"><img src="{html.escape(rel)}" alt="{html.escape(caption)}" '
                         f'style="max-width:100%;max-height:420px"></a><figcaption>{html.escape(caption)}</figcaption></figure>')
    return lines
def _link(out: Path, rel: str, text: str | None = None) -> str:
    exists = (out / rel).exists()
    label = html.escape(text or rel)
    return f'<a href="{html.escape(rel)}">{label}</a>' if exists else f"{label} <em>(not there yet)</em>"


def write_index(cfg: DemoConfig) -> Path:
    """``OUT/index.html``: what the demo made, linked, with the steps and their times."""
    out = Path(cfg.out)
    journal = _journal(out)
    from navsafe.data.root import DataRoot

    world = DataRoot(out / "world")
    label = world.synthetic_label() if world.path.is_dir() else None
    label = label or "SYNTHETIC DATA (navsafe embedded world)"  # the demo only ever runs on the embedded world

    def under_out(path: Path) -> str:
        return path.relative_to(out).as_posix()

    sections = [
        ("The world", [(under_out(world.marker_path), "what the world is"),
                       (under_out(world.filter_path("navtest")), "filtered navtest (scene filter)")]),
        ("Evaluations (per-category tables)",
         [(f"runs/{a}/categories.md", a) for a in ("human", "constant_velocity", "pdm_closed", "ego_status_mlp", "hydra",
                                                   "centaur", "hydra_se", "hydra_fallback")]),
        ("Planners", [("targets/manifest.json", "targets manifest")] + (
            [("models/hydra-s0/config.json", "hydra: the shipped checkpoint's configuration"),
             ("models/ego-s0/config.json", "Ego Status MLP: the shipped checkpoint's configuration")] if cfg.quick else
            [("models/hydra-s0/loss_curve.png", "hydra loss curve"),
             ("models/ego-s0/loss_curve.png", "Ego Status MLP loss curve")])),
        ("Curation", [("curation/ranking.md", "ranking of the weakest clips"), ("split/datasheet.md",
                                                                               "datasheet of the curated split"),
                      ("split/categories.csv", "curated labels"), ("split/navsafe_split.yaml", "the split as a scene filter"),
                      ("curation/clusters/fig3.png", "CLIP clusters: PCA and t-SNE (Fig. 3)"),
                      ("curation/clusters/periphery.md", "is the split in the periphery of the data?")]),
        ("Leaderboard", [("report/report.html", "leaderboard (HTML, with plots)"), ("report/report.md",
                                                                                  "leaderboard (Markdown)"),
                         ("report/report.csv", "leaderboard (CSV)")]),
        ("How it was made", [("commands.sh", "every command, in order"), ("demo.json", "the step journal"),
                             ("logs", "logs of every step")]),
    ]
    body = ["<h1>navsafe demo</h1>", f'<p class="synthetic"><strong>{html.escape(label)}</strong></p>' if label else ""]
    if cfg.quick:
        body.append(f"<p>World preset <code>{cfg.world_preset}</code>, seed {cfg.seed}. <strong>--quick:</strong> the "
                    "learned planners (Hydra and what builds on it, the Ego Status MLP) are the checkpoints shipped "
                    "with navsafe (<code>navsafe centaur pretrained</code>): trained on the filtered navtrain of the "
                    "mini world of seed 84, another world than this one, by "
                    "<code>scripts/build_demo_checkpoints.sh</code>. These pages show the machinery end to end, not "
                    "the paper's results (<code>navsafe centaur reproduce</code> is the long run; docs/centaur.md has "
                    "its measured numbers).</p>")
    else:
        body.append(f"<p>World preset <code>{cfg.world_preset}</code>, training preset <code>{cfg.train_preset}</code> "
                    f"on {cfg.train_tokens} sampled navtrain tokens, seed {cfg.seed}. The models are small and briefly "
                    "trained: these pages show the machinery end to end, not the paper's results (<code>navsafe "
                    "centaur reproduce</code> is the long run; docs/centaur.md has its measured numbers).</p>")
    body += _glance(out)
    body += _ttt_changes(out)
    for title, links in sections:
        body.append(f"<h2>{html.escape(title)}</h2><ul>")
        body += [f"<li>{_link(out, rel, text)}</li>" for rel, text in links]
        body.append("</ul>")
    notes = [s["note"] for s in journal.get("steps", {}).values() if s.get("note") and "index" not in str(s.get("log"))]
    if notes:
        body.append("<h2>Notes</h2><ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in notes) + "</ul>")
    rows = "".join(f"<tr><td>{html.escape(s['title'])}</td><td>{s['seconds']:.0f}</td>"
                   f"<td><code>{html.escape(s['command'] or '(in process)')}</code></td></tr>"
                   for s in journal.get("steps", {}).values())
    total = sum(s["seconds"] for s in journal.get("steps", {}).values())
    body.append(f"<h2>Steps ({total / 60:.1f} min in all)</h2><table><tr><th>step</th><th>seconds</th><th>command</th>"
                f"</tr>{rows}</table>")
    page = ("<!doctype html><html><head><meta charset='utf-8'><title>navsafe demo</title><style>"
            "body{font-family:sans-serif;max-width:70em;margin:2em auto;padding:0 1em}"
            ".synthetic{background:#fff3c4;padding:.5em}td,th{border-bottom:1px solid #ddd;padding:.2em .5em;"
            "text-align:left;vertical-align:top}code{font-size:.85em}</style></head><body>"
            + "\n".join(body) + "</body></html>\n")
    path = out / "index.html"
    path.write_text(page)
    return path
