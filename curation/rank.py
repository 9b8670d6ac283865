"""Rank clips and frames for labelling: weakest first (seed paper Sec. 4, step 1).

Two signals per frame (token):

* **planner PDMS**: the mean over the given evaluation runs (any planners; the paper used
  Hydra-MDP) of each run's PDMS, invalid tokens counting 0, and likewise each subscore;
* **difficulty** (beyond the paper, planner-agnostic): the share of a planning vocabulary
  (``hydra_mdp_8192`` by default) whose PDMS reaches 0.8 on the frame, scored by ``navsafe.pdms``
  from the frame's metric cache. A frame where few vocabulary trajectories drive well is hard for
  any scoring planner, also one nobody has run yet. Cached per token in ``difficulty.parquet``
  (keyed by the metric cache's input digest, the vocabulary's sha256 and the PDMS config), so a
  rerun or another ranking of the same data costs nothing.

The frame's ranking score (lower = harder) is its planner PDMS when only runs are given, its
difficulty when only that is, and with both ``w * P(pdms) + (1 - w) * P(difficulty)``, ``P`` the
percentile rank within the ranked frames (0..1, ties averaged) and ``w`` = ``--weight`` (0.5): the
difficulty of a frame is a share of a few percent, so the raw values would not weigh alike. A
clip's score is the mean over its frames. Clips are sorted by score (ascending, ties by log name), frames within a
clip likewise; ``rank`` numbers the frames in that order: the order of the label queue.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from navsafe.errors import NavsafeError
from navsafe.evaluate.results import SUBSCORES
from navsafe.evaluate.stats import scores_by_token
from navsafe.user_files import read_json

DIFFICULTY_THRESHOLD = 0.8
RANKING = "ranking.parquet"
CLIPS = "clips.parquet"
DIFFICULTY = "difficulty.parquet"


class RankError(NavsafeError):
    """Bad input to the ranking (one line naming the run, file or token)."""


@dataclass(frozen=True)
class RunInfo:
    path: Path
    agent: str
    split: str
    data_label: str
    results: pd.DataFrame  # token-indexed, invalid rows as 0
    poses: dict[str, np.ndarray]
    metric_cache: Path | None = None  # where the run's metric caches are


def read_run(path: str | Path) -> RunInfo:
    """A finished ``navsafe eval`` run folder (manifest.json + results.parquet)."""
    from navsafe.evaluate.results import read_trajectories

    path = Path(path)
    manifest_path = path / "manifest.json"
    if not manifest_path.is_file():
        raise RankError(f"{path}: not a finished eval run (no manifest.json)")
    manifest = read_json(manifest_path, "run manifest")
    for key in ("agent", "split"):
        if key not in manifest:
            raise RankError(f"{manifest_path}: no '{key}' field; not a navsafe eval manifest")
    res_path = path / "results.parquet"
    if not res_path.is_file():
        raise RankError(f"{path}: no results.parquet (run not finished?)")
    df = pd.read_parquet(res_path)
    missing = {"token", "log_name", "valid", "pdms", *SUBSCORES} - set(df.columns)
    if missing:
        raise RankError(f"{res_path}: missing column(s) {', '.join(sorted(missing))}")
    cols = ["pdms", *SUBSCORES]
    df = scores_by_token(df, cols)  # the invalid rule: navsafe.evaluate.stats
    return RunInfo(path, str(manifest["agent"]), str(manifest["split"]), str(manifest.get("data_label", "?")),
                   df[["log_name", *cols]], read_trajectories(path),
                   Path(manifest["metric_cache"]) if manifest.get("metric_cache") else None)


# ------------------------------------------------------------------------- difficulty
_DIFF: dict[str, Any] = {}


def _init_difficulty(cache_dir: str, vocab_name: str) -> None:
    from navsafe.pdms.api import limit_blas_for_process
    from navsafe.pdms.cache_store import MetricCacheStore
    from navsafe.pdms.vocabulary_scorer import VocabularyScorer
    from navsafe.vocab import load_vocabulary

    limit_blas_for_process()
    vocab = load_vocabulary(vocab_name)
    _DIFF.update(store=MetricCacheStore(cache_dir),
                 scorer=VocabularyScorer(np.asarray(vocab.poses, dtype=np.float64), vocab.interval_s))


def _difficulty_of(task: tuple[str, str]) -> tuple[str, float, str | None]:
    token, inputs = task
    try:
        ctx = _DIFF["store"].load(token, inputs).scoring_context()
        scores = _DIFF["scorer"].score(ctx)["score"].to_numpy()
        return token, float((scores >= DIFFICULTY_THRESHOLD).mean()), None
    except Exception as exc:  # noqa: BLE001 - reported per token, the caller refuses the ranking
        return token, float("nan"), f"{type(exc).__name__}: {exc}"


def vocabulary_difficulty(data_root: str | Path, split: str, tokens: list[str], cache_file: Path,
                          vocab: str = "hydra_mdp_8192", workers: int = 1, progress=None,
                          metric_cache: Path | None = None) -> pd.Series:
    """``token -> share of the vocabulary with PDMS >= 0.8``, from the cache file where it holds a
    value for the same inputs, vocabulary and PDMS config, else scored now (and added to it).
    ``metric_cache``: the metric cache folder (default: where ``navsafe eval`` keeps it)."""
    import pyarrow as pa

    from navsafe.data.loader import SceneLoader
    from navsafe.evaluate.results import write_table
    from navsafe.evaluate.run import default_cache_dir
    from navsafe.parallel import map_tokens
    from navsafe.pdms.cache_store import MetricCacheStore
    from navsafe.vocab import load_vocabulary

    loader = SceneLoader(data_root, split)
    cache_dir = metric_cache or default_cache_dir(data_root, cache_file.parent)
    store = MetricCacheStore(cache_dir)
    sha = load_vocabulary(vocab).sha256
    unknown = [t for t in tokens if t not in loader]
    if unknown:
        raise RankError(f"token {unknown[0]} (and {len(unknown) - 1} more): not in split '{split}' of {data_root}")
    inputs = {t: store.inputs_of(loader, t) for t in tokens}
    missing = [t for t in tokens if not store.has(t, inputs[t])]
    if missing:
        raise RankError(f"token {missing[0]} (and {len(missing) - 1} more): no metric cache in {cache_dir} built from "
                        "this data; run `navsafe eval` (or `navsafe pdms cache`) on the split first")
    old = pd.read_parquet(cache_file) if cache_file.is_file() else pd.DataFrame(
        columns=["token", "inputs", "vocab_sha256", "pdms_config", "difficulty"])
    key = old.set_index("token") if len(old) else old
    cfg_hash = store.config_hash
    have: dict[str, float] = {}
    for t in tokens:
        if len(key) and t in key.index:
            row = key.loc[t]
            if row["inputs"] == inputs[t] and row["vocab_sha256"] == sha and row["pdms_config"] == cfg_hash:
                have[t] = float(row["difficulty"])
    todo = [t for t in tokens if t not in have]
    new_rows = []
    failed = []
    for i, (token, value, error) in enumerate(map_tokens(_difficulty_of, [(t, inputs[t]) for t in todo],
                                                         workers=workers, initializer=_init_difficulty,
                                                         initargs=(str(cache_dir), vocab))):
        if error:
            failed.append((token, error))
        else:
            have[token] = value
            new_rows.append({"token": token, "inputs": inputs[token], "vocab_sha256": sha, "pdms_config": cfg_hash,
                             "difficulty": value})
        if progress:
            progress(i + 1, len(todo), token)
        if new_rows and len(new_rows) % 50 == 0:  # nothing lost on a crash: the cache grows as we go
            _write_difficulty(cache_file, old, new_rows, write_table, pa)
    if new_rows:
        _write_difficulty(cache_file, old, new_rows, write_table, pa)
    if failed:
        raise RankError(f"difficulty of {len(failed)} token(s) failed (first: {failed[0][0]}: {failed[0][1]})")
    return pd.Series({t: have[t] for t in tokens}, name="difficulty")


def _write_difficulty(cache_file: Path, old: pd.DataFrame, new_rows: list[dict], write_table, pa) -> None:
    frame = pd.concat([old, pd.DataFrame(new_rows)], ignore_index=True).drop_duplicates("token", keep="last")
    cache_file.parent.mkdir(parents=True, exist_ok=True)
    write_table(cache_file, pa.Table.from_pandas(frame.astype({"difficulty": float}), preserve_index=False))


# ------------------------------------------------------------------------- ranking
@dataclass(frozen=True)
class Ranking:
    frames: pd.DataFrame  # one row per frame, in queue order
    clips: pd.DataFrame  # one row per clip, weakest first
    split: str
    data_label: str
    planners: tuple[str, ...]
    weight: float


def rank(runs: list[RunInfo], difficulty: pd.Series | None = None, weight: float = 0.5,
         split: str | None = None, data_label: str | None = None, logs: dict[str, str] | None = None) -> Ranking:
    """Frames and clips sorted weakest first (see the module for the score).

    ``runs`` must share one split; the frames are those every run scored. Without runs,
    ``difficulty`` (and ``logs``: token -> log name, ``split``) alone rank the frames."""
    if not runs and difficulty is None:
        raise RankError("rank: give evaluation runs (--runs), the vocabulary difficulty (--difficulty), or both")
    if not 0.0 <= weight <= 1.0:
        raise RankError(f"--weight {weight}: must lie in [0, 1]")
    splits = {r.split for r in runs}
    if len(splits) > 1:
        detail = ", ".join(f"{r.path} ({r.split})" for r in runs)
        raise RankError(f"the runs are of different splits: {detail}; rank one split at a time")
    split = runs[0].split if runs else split
    if split is None:
        raise RankError("rank: the split is unknown")
    cols = ["pdms", *SUBSCORES]
    if runs:
        common = set(runs[0].results.index)
        for r in runs[1:]:
            common &= set(r.results.index)
        if not common:
            raise RankError("the runs share no token; were they run on the same scene filter?")
        tokens = sorted(common)
        mean = sum(r.results.loc[tokens, cols] for r in runs) / len(runs)
        frames = mean.copy()
        frames.insert(0, "log_name", runs[0].results.loc[tokens, "log_name"])
        poses_run = next((r for r in runs if r.poses), None)
        frames["planner_poses"] = [poses_run.poses[t].tolist() if poses_run and t in poses_run.poses else None
                                   for t in tokens]
        frames["planner_poses_from"] = poses_run.agent if poses_run else None
    else:
        tokens = sorted(difficulty.index)
        frames = pd.DataFrame(index=pd.Index(tokens, name="token"))
        frames["log_name"] = [logs[t] for t in tokens] if logs else ""
        for c in cols:
            frames[c] = np.nan
        frames["planner_poses"] = None
        frames["planner_poses_from"] = None
    frames.index.name = "token"
    if difficulty is not None:
        lost = sorted(set(tokens) - set(difficulty.index))
        if lost:
            raise RankError(f"token {lost[0]}: scored by the runs but has no difficulty")
        frames["difficulty"] = difficulty.loc[tokens].to_numpy()
    else:
        frames["difficulty"] = np.nan
    w = weight if (runs and difficulty is not None) else (1.0 if runs else 0.0)
    if runs and difficulty is not None:  # both: percentile ranks, so that neither scale dominates
        frames["score"] = (w * frames["pdms"].rank(pct=True, method="average")
                           + (1 - w) * frames["difficulty"].rank(pct=True, method="average"))
    else:
        frames["score"] = frames["pdms"] if runs else frames["difficulty"]
    clip = frames.groupby("log_name").agg(frames=("score", "size"), score=("score", "mean"), pdms=("pdms", "mean"),
                                         difficulty=("difficulty", "mean"))
    clip = clip.reset_index().sort_values(["score", "log_name"], kind="stable").reset_index(drop=True)
    clip["clip_rank"] = np.arange(len(clip))
    frames = frames.reset_index().merge(clip[["log_name", "clip_rank", "score", "pdms"]].rename(
        columns={"score": "clip_score", "pdms": "clip_pdms"}), on="log_name")
    frames = frames.sort_values(["clip_rank", "score", "token"], kind="stable").reset_index(drop=True)
    frames["rank"] = np.arange(len(frames))
    frames["split"] = split
    planners = tuple(r.agent for r in runs)
    frames["planners"] = [list(planners)] * len(frames)
    label = data_label or (runs[0].data_label if runs else "?")
    return Ranking(frames, clip, split, label, planners, w)


def write_ranking(ranking: Ranking, out: Path, sources: dict[str, Any], seconds: float) -> dict[str, Path]:
    """``ranking.parquet`` (frames), ``clips.parquet``, ``ranking.md``, ``manifest.json`` in ``out``."""
    from navsafe import __version__
    from navsafe.evaluate.results import write_json

    out.mkdir(parents=True, exist_ok=True)
    paths = {"ranking": out / RANKING, "clips": out / CLIPS, "markdown": out / "ranking.md",
             "manifest": out / "manifest.json"}
    for key, frame in (("ranking", ranking.frames), ("clips", ranking.clips)):
        tmp = paths[key].with_name(paths[key].name + ".tmp")
        frame.to_parquet(tmp, index=False)
        tmp.replace(paths[key])
    paths["markdown"].write_text(ranking_markdown(ranking))
    write_json(paths["manifest"], {
        "navsafe_version": __version__, "split": ranking.split, "data_label": ranking.data_label,
        "synthetic": ranking.data_label.startswith("SYNTHETIC"), "planners": list(ranking.planners),
        "weight": ranking.weight, "n_frames": len(ranking.frames), "n_clips": len(ranking.clips),
        "score": ("frame: pdms (runs only) | difficulty (difficulty only) | w * P(pdms) + (1 - w) * P(difficulty), "
                  "P = percentile rank among the frames; clip = mean over its frames; lower = harder"),
        "difficulty_threshold": DIFFICULTY_THRESHOLD, "sources": sources, "seconds": seconds,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
    return paths


def ranking_markdown(ranking: Ranking, top: int = 30) -> str:
    lines = [f"# Clips ranked weakest first ({ranking.split})", ""]
    if ranking.data_label.startswith("SYNTHETIC"):
        lines += [f"_{ranking.data_label}_", ""]
    lines += [f"Planners: {', '.join(ranking.planners) or 'none (vocabulary difficulty only)'}; score = "
              f"{_formula(ranking)}; {len(ranking.clips)} clips, "
              f"{len(ranking.frames)} frames. The weakest {min(top, len(ranking.clips))} clips:", "",
              "| rank | clip | frames | score | mean PDMS | mean difficulty |", "|---|---|---|---|---|---|"]
    for _, r in ranking.clips.head(top).iterrows():
        lines.append(f"| {r['clip_rank']} | {r['log_name']} | {r['frames']} | {r['score']:.3f} | "
                     f"{_pct(r['pdms'])} | {_pct(r['difficulty'])} |")
    return "\n".join(lines) + "\n"


def _formula(ranking: Ranking) -> str:
    has_difficulty = ranking.frames["difficulty"].notna().any()
    if ranking.planners and has_difficulty:
        return f"{ranking.weight:g} x P(PDMS) + {1 - ranking.weight:g} x P(difficulty) (percentile ranks)"
    return "mean PDMS of the planners" if ranking.planners else "vocabulary difficulty"


def _pct(x: float) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{100 * x:.1f}"


# ------------------------------------------------------------------------- recall on the embedded world
def category_recall(ranking: Ranking, categories: dict[str, str], fractions=(0.1, 0.2, 0.5)) -> pd.DataFrame:
    """Share of the category frames (``categories``: token -> category; ``ordinary`` and its older
    spellings, :func:`navsafe.categories.is_ordinary`, not counted) that lie in the weakest ``fraction`` of clips, per fraction; with the share of all
    frames those clips hold (what a random clip order would recall on average)."""
    frames = ranking.frames
    from navsafe.categories import is_ordinary

    is_cat = ~frames["token"].map(categories).map(is_ordinary).astype(bool)
    n_cat = int(is_cat.sum())
    rows = []
    for f in fractions:
        k = int(np.ceil(f * len(ranking.clips)))
        chosen = frames["clip_rank"] < k
        rows.append({"weakest_clips": f, "clips": k, "frames_share": float(chosen.mean()),
                     "recall": float((chosen & is_cat).sum() / n_cat) if n_cat else float("nan"),
                     "precision": float((chosen & is_cat).sum() / max(int(chosen.sum()), 1))})
    return pd.DataFrame(rows)
