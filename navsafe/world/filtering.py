"""NAVSIM's split filtering, applied to the embedded world when it is generated.

NAVSIM's ``navtrain`` and ``navtest`` are not every frame of their logs (Dauner et al., *NAVSIM:
Data-Driven Non-Reactive Autonomous Vehicle Simulation and Benchmarking*, NeurIPS 2024 Datasets
and Benchmarks, its data curation, "filtering for challenging scenes"): frames that a constant-velocity agent
already solves (PDMS of at least 0.8) are dropped as trivial, and frames whose logged human
trajectory scores below 0.8 are dropped as unsolvable or mislabelled. The rule below applies the
same two thresholds, scored with navsafe's own NAVSIM v1.1 PDMS: the metric cache ``navsafe eval``
builds (with PDM-Closed), the ``human`` and ``constant_velocity`` agents, their outputs validated
as eval validates them, and both trajectories scored in one ``score_trajectories`` call, which
scores each pairwise against PDM-Closed exactly as a call with that trajectory alone (a test
checks the filter's scores against ``navsafe eval``'s).

What it writes into a world ``DIR``:

* ``DIR/metric_cache/``: the metric caches it built (every later ``navsafe eval`` on the world
  reuses them);
* ``DIR/navsafe_world/filter_runs/<split name>.jsonl``: the journal of scored tokens (a killed
  generation resumes the filtering where it stopped);
* ``DIR/navsafe_world/filter_scores.parquet``: every subscore of both agents per candidate token;
* ``DIR/navsafe_world/split_filter.csv``: one row per candidate token: split, log, category,
  human and constant-velocity PDMS, ``kept`` and the reason it was dropped;
* ``DIR/scene_filters/navtest.yaml`` / ``navtrain.yaml`` / ``navval.yaml``: the kept tokens (and
  their logs), as NAVSIM's own filters list them; ``*_all.yaml`` stay unfiltered; ``navval`` is the
  train logs held out for validation (never in navtrain);
* ``DIR/scene_filters/navsafe.yaml``: the kept navtest tokens that carry a category.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from navsafe.categories import ORDINARY, is_ordinary
from navsafe.data.root import METRIC_CACHE_DIR, SPLIT_LOGS, DataRoot
from navsafe.data.scene_filter import read_scene_filter, write_scene_filter

#: split name -> log folder under navsim_logs/
#: (navval: train logs held out for choosing hyperparameters, thresholds, epochs; never navtest)
SPLITS: dict[str, str] = {name: SPLIT_LOGS[name] for name in ("navtest", "navtrain", "navval")}
#: the navsafe split: the filtered navtest tokens in a category (a subset of navtest, as in NAVSIM)
NAVSAFE_SPLIT = "navsafe"
FILTER_TABLE = "split_filter.csv"
CACHE_DIR = METRIC_CACHE_DIR
FILTER_COLUMNS = ("token", "split", "log_name", "category", "human_pdms", "constant_velocity_pdms", "kept", "reason")

ProgressCallback = Callable[[int, int, str], None]


@dataclass(frozen=True)
class SplitFilterRule:
    """NAVSIM's two thresholds (NAVSIM paper, data curation): a token is kept when the constant-velocity
    agent scores below ``trivial_cv_pdms`` and the logged human at least ``human_min_pdms``."""

    trivial_cv_pdms: float = 0.8
    human_min_pdms: float = 0.8

    def verdict(self, human_pdms: float, cv_pdms: float, human_error: str | None = None,
                cv_error: str | None = None) -> tuple[bool, str]:
        """``(kept, reason)`` for one token; a token that could not be scored is dropped with why."""
        if human_error:
            return False, f"human not scored: {human_error}"
        if cv_error:
            return False, f"constant velocity not scored: {cv_error}"
        if human_pdms < self.human_min_pdms:
            return False, f"human PDMS {human_pdms:.3f} < {self.human_min_pdms}"
        if cv_pdms >= self.trivial_cv_pdms:
            return False, f"trivial: constant velocity PDMS {cv_pdms:.3f} >= {self.trivial_cv_pdms}"
        return True, "kept"


DEFAULT_RULE = SplitFilterRule()


def all_filter_path(root: Path, name: str) -> Path:
    return DataRoot(root).all_filter_path(name)


AGENTS = ("human", "constant_velocity")
SCORES_TABLE = "filter_scores.parquet"


def filter_world(root: str | Path, workers: int = 1, rule: SplitFilterRule = DEFAULT_RULE,
                 categories: dict[str, str] | None = None, progress: ProgressCallback | None = None,
                 known: dict[str, dict] | None = None) -> list[dict]:
    """Score every candidate token of both splits with the human and constant velocity, write the
    filtered scene filters, ``split_filter.csv`` and ``filter_scores.parquet``; returns the rows of
    the CSV.

    ``progress(done, total, what)`` is called per token of each stage (caches, then scoring).
    ``known``: ``token -> record`` of tokens this world's generation has scored already
    (:func:`score_log_records` on the same caches: the category logs of the top-up rounds); they
    go into the split's journal as they are instead of being scored again.
    Raises :class:`~navsafe.evaluate.run.EvalInfrastructureError` when caches or scenes fail."""
    root = Path(root)
    side = root / "navsafe_world"
    rows: list[dict] = []
    scores: list[dict] = []
    for name, split in SPLITS.items():
        all_yaml = all_filter_path(root, name)
        if not all_yaml.exists() or read_scene_filter(all_yaml).log_names is None:
            continue  # no logs in this split
        scored = _score_split(root, name, split, all_yaml, workers, progress, known)
        kept_tokens, kept_logs = [], set()
        for token, rec in scored.items():
            h, c = rec["human"], rec["constant_velocity"]
            kept, reason = rule.verdict(_num(h["pdms"]), _num(c["pdms"]), h["error"], c["error"])
            rows.append({"token": token, "split": name, "log_name": rec["log_name"],
                         "category": (categories or {}).get(token, ORDINARY), "human_pdms": _num(h["pdms"]),
                         "constant_velocity_pdms": _num(c["pdms"]), "kept": kept, "reason": reason})
            for agent in AGENTS:
                scores.append({"token": token, "split": name, "log_name": rec["log_name"], "agent": agent,
                               **{k: (_num(v) if k != "error" else v) for k, v in rec[agent].items()}})
            if kept:
                kept_tokens.append(token)
                kept_logs.add(rec["log_name"])
        # NAVSIM's own filters list tokens (and their logs); an empty list keeps nothing
        write_scene_filter(root / "scene_filters" / f"{name}.yaml",
                           dataclasses.replace(read_scene_filter(all_yaml), log_names=tuple(sorted(kept_logs)),
                                               tokens=tuple(sorted(kept_tokens))))
    _write_navsafe_filter(root, rows)
    rows.sort(key=lambda r: (r["split"], r["log_name"], r["token"]))
    with (side / FILTER_TABLE).open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FILTER_COLUMNS)
        w.writeheader()
        for row in rows:
            w.writerow({**row, "human_pdms": _fmt(row["human_pdms"]),
                        "constant_velocity_pdms": _fmt(row["constant_velocity_pdms"])})
    import pandas as pd

    table = pd.DataFrame(scores).sort_values(["split", "log_name", "token", "agent"], kind="mergesort")
    table.to_parquet(side / SCORES_TABLE, index=False)
    return rows


def score_log_records(root: str | Path, split: str, log_names: list[str], name: str, workers: int = 1,
                      progress: ProgressCallback | None = None) -> dict[str, dict]:
    """``token -> {"token", "log_name", "human": scores, "constant_velocity": scores}`` for every
    candidate token of ``log_names`` (in the log folder ``split``), scored as :func:`filter_world`
    scores them: the metric caches it builds stay in the world's cache (the later
    :func:`filter_world` reuses them, and the records: its ``known``), the journal is
    ``filter_runs/<name>.jsonl`` beside the filter of those logs, ``filter_runs/<name>.yaml``."""
    from navsafe.data.scene_filter import SceneFilter

    root = Path(root)
    path = root / "navsafe_world" / "filter_runs" / f"{name}.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_scene_filter(path, SceneFilter(frame_interval=1, log_names=tuple(sorted(log_names))))
    return _score_split(root, name, split, path, workers, progress)


def verdicts(scored: dict[str, dict], rule: SplitFilterRule = DEFAULT_RULE) -> dict[str, tuple[str, bool]]:
    """``token -> (log_name, kept)`` of :func:`score_log_records`' records under ``rule`` (the
    verdicts :func:`filter_world` gives them)."""
    out = {}
    for token, rec in scored.items():
        h, c = rec["human"], rec["constant_velocity"]
        out[token] = (rec["log_name"], rule.verdict(_num(h["pdms"]), _num(c["pdms"]), h["error"], c["error"])[0])
    return out


def _write_navsafe_filter(root: Path, rows: list[dict]) -> None:
    """``navsafe.yaml``: the kept navtest tokens with a category (and their logs), from the verdict rows."""
    navtest = DataRoot(root).filter_path("navtest")
    if not navtest.exists():
        return
    kept = [r for r in rows if r["split"] == "navtest" and r["kept"] and not is_ordinary(r["category"])]
    write_scene_filter(DataRoot(root).filter_path(NAVSAFE_SPLIT),
                       dataclasses.replace(read_scene_filter(navtest), log_names=tuple(sorted({r["log_name"] for r in kept})),
                                           tokens=tuple(sorted(r["token"] for r in kept))))


def _score_split(root: Path, name: str, split: str, all_yaml: Path, workers: int,
                 progress: ProgressCallback | None, known: dict[str, dict] | None = None) -> dict[str, dict]:
    """``token -> {"log_name", "human": scores, "constant_velocity": scores}`` for every candidate
    token of a split, resumable through a journal; ``known`` records (of the same caches) are
    journaled as they are, not scored again."""
    from navsafe import __version__
    from navsafe.data.loader import SceneLoader
    from navsafe.evaluate.results import Journal, stable_hash
    from navsafe.evaluate.run import INFRASTRUCTURE_ERROR, EvalInfrastructureError
    from navsafe.parallel import map_tokens
    from navsafe.pdms.cache_store import MetricCacheStore
    from navsafe.pdms.config import DEFAULT_CONFIG

    sf = read_scene_filter(all_yaml)
    loader = SceneLoader(root, split, sf)
    tokens = loader.tokens()
    store = MetricCacheStore(root / CACHE_DIR)
    journal_path = root / "navsafe_world" / "filter_runs" / f"{name}.jsonl"
    journal_path.parent.mkdir(parents=True, exist_ok=True)
    journal = Journal(journal_path, stable_hash({"scene_filter": sf.to_dict(), "agents": AGENTS,
                                                 "pdms": DEFAULT_CONFIG.config_hash(), "navsafe": __version__}))
    done = journal.load()
    for token in tokens if known else ():
        rec = known.get(token)
        if rec is not None and token not in done and INFRASTRUCTURE_ERROR not in rec:
            journal.append(rec)
            done[token] = rec
    missing = [t for t in tokens if not store.has(t, store.inputs_of(loader, t))]
    if missing:
        backend = "sequential" if workers <= 1 else "process"

        def journal_scores(token: str, record: dict) -> None:
            # scored in the worker from the cache it has just built (what _score_token does from the file)
            if token not in done and INFRASTRUCTURE_ERROR not in record:
                journal.append(record)
                done[token] = record

        report = store.build(loader, missing, workers=workers, backend=backend,
                             progress=_staged(progress, f"{name}: metric caches"), force=True,
                             after=_score_built, on_after=journal_scores)
        if report.failed:
            token, reason = next(iter(report.failed.items()))
            raise EvalInfrastructureError(f"{report.n_failed} of {len(missing)} metric caches of the world's {name} "
                                          f"could not be built (first: token {token}: {reason})")
    todo = [t for t in tokens if t not in done]
    stage = _staged(progress, f"{name}: human and constant velocity")
    records = map_tokens(_score_token, todo, backend="sequential" if workers <= 1 else "process",
                         workers=workers, initializer=_init_scorer, initargs=(str(root), split, sf),
                         on_crash=lambda t, reason: {**_crashed(t, reason), "log_name": loader.log_of(t)})
    failed = journal.record_all(records, done, INFRASTRUCTURE_ERROR, stage, len(todo))
    if failed:
        raise EvalInfrastructureError(f"{len(failed)} of {len(todo)} tokens of the world's {name} could not be "
                                      f"scored (first: token {failed[0]['token']}: {failed[0][INFRASTRUCTURE_ERROR]})")
    return {t: done[t] for t in tokens}


_SCORER: dict = {}


def _init_scorer(root: str, split: str, scene_filter) -> None:
    from navsafe.pdms.api import limit_blas_for_process

    limit_blas_for_process()
    from navsafe.agents import load_agent
    from navsafe.data.loader import SceneLoader
    from navsafe.pdms.cache_store import MetricCacheStore

    # inputs: the metric-cache input digest per log (it depends on the log and map files only)
    _SCORER.update(loader=SceneLoader(root, split, scene_filter), store=MetricCacheStore(Path(root) / CACHE_DIR),
                   agents={a: load_agent(a) for a in AGENTS}, inputs={})


def _score_token(token: str) -> dict:
    """Both agents' trajectories for ``token``, validated as eval does, scored in one call."""
    from navsafe.evaluate.run import INFRASTRUCTURE_ERROR

    loader, store, agents = _SCORER["loader"], _SCORER["store"], _SCORER["agents"]
    log_name = loader.log_of(token)
    try:
        inputs = _SCORER["inputs"].get(log_name) or _SCORER["inputs"].setdefault(log_name, store.inputs_of(loader, token))
        cache = store.load(token, inputs)
    except Exception as exc:  # noqa: BLE001 - data, not the agents
        return {"token": token, INFRASTRUCTURE_ERROR: f"{type(exc).__name__}: {exc}"}
    return _score_cache(cache, loader, agents)


def _score_built(cache, loader) -> dict:
    """:func:`_score_token` in a cache-building worker, on the cache it has just built and written
    (``MetricCacheStore.build``'s ``after``): the same scores, without reading the file back."""
    from navsafe.evaluate.run import INFRASTRUCTURE_ERROR

    try:
        if "agents" not in _SCORER:
            from navsafe.agents import load_agent

            _SCORER["agents"] = {a: load_agent(a) for a in AGENTS}
        return _score_cache(cache, loader, _SCORER["agents"])
    except Exception as exc:  # noqa: BLE001 - never raise in the builder: the token is scored again later
        return {"token": cache.token, INFRASTRUCTURE_ERROR: f"{type(exc).__name__}: {exc}"}


def _score_cache(cache, loader, agents: dict) -> dict:
    """Both agents' rows for the token of ``cache`` (a :class:`~navsafe.pdms.metric_cache.MetricCache`)."""
    import numpy as np

    from navsafe.evaluate.results import SUBSCORES
    from navsafe.evaluate.run import INFRASTRUCTURE_ERROR
    from navsafe.evaluate.validate import trajectory_poses
    from navsafe.pdms.api import score_trajectories

    token = cache.token
    log_name = loader.log_of(token)
    try:
        context = cache.scoring_context()
        agent_input = loader.agent_input(token)
    except Exception as exc:  # noqa: BLE001 - data, not the agents
        return {"token": token, INFRASTRUCTURE_ERROR: f"{type(exc).__name__}: {exc}"}
    poses, out = {}, {"token": token, "log_name": log_name}
    for name, agent in agents.items():
        try:
            # the human is log replay: its future poses straight from the log (what HumanAgent returns
            # from the full scene, without parsing the boxes; a test checks the two agree)
            poses[name] = trajectory_poses(loader.human_trajectory(token) if name == "human"
                                           else agent.compute_trajectory(agent_input))
        except Exception as exc:  # noqa: BLE001 - an invalid output or a raise: that agent's result here
            out[name] = _invalid(f"{type(exc).__name__}: {exc}")
    if poses:
        try:
            table = score_trajectories(np.stack(list(poses.values())), context)
        except Exception as exc:  # noqa: BLE001 - the scorer failing on valid trajectories is ours
            return {"token": token, INFRASTRUCTURE_ERROR: f"scoring failed: {type(exc).__name__}: {exc}"}
        for (name, _), (_, row) in zip(poses.items(), table.iterrows()):
            out[name] = {"pdms": float(row["score"]), "error": None, **{k: float(row[k]) for k in SUBSCORES}}
    return out


def _invalid(reason: str) -> dict:
    from navsafe.evaluate.results import SUBSCORES

    return {"pdms": math.nan, "error": reason, **{k: math.nan for k in SUBSCORES}}


def _crashed(token: str, reason: str) -> dict:
    return {"token": token, "log_name": None, **{a: _invalid(reason) for a in AGENTS}}


def read_filter_table(root: str | Path):
    """``split_filter.csv`` of a world as a pandas DataFrame (None if the world has none)."""
    import pandas as pd

    path = Path(root) / "navsafe_world" / FILTER_TABLE
    if not path.exists():
        return None
    return pd.read_csv(path, dtype={"token": str, "split": str, "log_name": str, "category": str, "reason": str})


def _staged(progress: ProgressCallback | None, stage: str) -> ProgressCallback | None:
    if progress is None:
        return None
    return lambda done, total, what: progress(done, total, f"{stage} {what}")


def _num(value) -> float:
    """A journal number (None for NaN, as JSON writes it) as a float."""
    return math.nan if value is None else float(value)


def _fmt(x: float) -> str:
    return "" if math.isnan(x) else f"{x:.6f}"
