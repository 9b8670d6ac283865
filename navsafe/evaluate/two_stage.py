"""NAVSIM v2's two-stage pseudo-simulation score (``navsafe eval --two-stage MAPPING``).

Stage one scores the first-stage tokens (each ``now`` and its ``prev`` 0.5 s before), stage two the
synthetic second-stage scenes (:mod:`navsafe.world.second_stage` renders them on the embedded world), both
with NAVSIM v2's first-stage EPDMS rows (:mod:`navsafe.pdms.epdms`; synthetic scenes, 17-character tokens,
without the human filter). Then, as ``navsim/planning/script/run_pdm_score.py`` (main, 0a380a9):

* ``SceneAggregator.aggregate_scores``: EC of every pair, the first stage's ``(now, prev)`` and each second
  stage's ``(synthetic now, synthetic prev)``, is given to **both** tokens of the pair; the weight of a
  second-stage token is a Gaussian kernel of the squared distance between the first-stage frame's
  *predicted* 4 s end point (the agent's last pose, not its rollout) and the synthetic scene's start (its
  rear axle): ``exp(-d^2 / (2 * 0.1))``, normalised over the pair list (uniform when they sum to about 0);
  first-stage tokens weigh 1;
* ``compute_final_scores``: each row's score with EC (``/ 16``);
* ``calculate_individual_mapping_scores``: per mapping, for every score column, ``(s1(now) * S2(now) +
  s1(prev) * S2(prev)) / 2`` with ``S2`` the weighted mean over the synthetic scenes of that frame; the
  reported scores are the means over mappings (``extended_pdm_score_combined``), and the stage means over the
  groups (``_stage_one``, ``_stage_two``).

A token whose agent output was invalid counts 0 in every column (navsafe's rule; NAVSIM's rows would be NaN)
and its end point is unknown, so its second stage is weighted uniformly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from navsafe.errors import NavsafeError

#: ``SceneAggregator.sigma_squared``
SIGMA_SQUARED = 0.1
#: the score columns ``calculate_individual_mapping_scores`` averages (PDMResults' subscores, EC, the score)
SCORE_COLUMNS = ("no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
                 "traffic_light_compliance", "ego_progress", "time_to_collision_within_bound", "lane_keeping",
                 "history_comfort", "two_frame_extended_comfort", "score")


@dataclass
class TwoStageResult:
    out_dir: Path
    summary: dict
    groups: pd.DataFrame
    tokens: pd.DataFrame
    category_table: pd.DataFrame | None = None


def gaussian_weights(end_xy: np.ndarray | None, starts_xy: np.ndarray) -> np.ndarray:
    """``calculate_pseudo_closed_loop_weights``: ``(K,)`` normalised kernel weights of K second-stage starts."""
    if end_xy is None:
        return np.full(len(starts_xy), 1.0 / len(starts_xy))
    d2 = ((starts_xy - np.asarray(end_xy)[None]) ** 2).sum(axis=1)
    w = np.exp(-d2 / (2 * SIGMA_SQUARED))
    total = w.sum()
    if np.isclose(total, 0.0) or np.isnan(total):
        return np.full(len(starts_xy), 1.0 / len(starts_xy))
    return w / total


def end_point_xy(poses: np.ndarray, rear_axle: np.ndarray) -> np.ndarray:
    """The last of the agent's ``(K, 3)`` ego-frame poses in the global frame (``relative_to_absolute_poses``)."""
    x0, y0, h0 = rear_axle[:3]
    px, py = poses[-1, 0], poses[-1, 1]
    return np.array([x0 + math.cos(h0) * px - math.sin(h0) * py, y0 + math.sin(h0) * px + math.cos(h0) * py])


def aggregate_two_stage(two, rows: dict[str, dict[str, Any]], caches: dict[str, Any]) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    """The two-stage scores from per-token rows (``epdms_*`` columns and ``poses``) and metric caches.

    Returns ``(tokens, groups, summary)``: per token its stage, EC, weight and score; per mapping the two
    groups and their mean; the combined, stage-one and stage-two means of every score column."""
    from navsafe.pdms.epdms import SUBSCORES, EPDMSContext, final_score, simulate_v2, two_frame_extended_comfort

    states: dict[str, np.ndarray] = {}

    def rollout(tok: str) -> np.ndarray | None:
        r = rows[tok]
        if not r.get("valid") or r.get("poses") is None:
            return None
        if tok not in states:
            states[tok] = simulate_v2(np.asarray(r["poses"])[None], EPDMSContext.from_cache(caches[tok]))[0][1]
        return states[tok]

    def ec(now: str, prev: str) -> float:
        a, b = rollout(now), rollout(prev)
        if a is None or b is None:
            return 0.0
        gap = (caches[now].timestamp_us - caches[prev].timestamp_us) * 1e-6
        return two_frame_extended_comfort(a, b, gap)

    table: dict[str, dict[str, float]] = {}

    def put(tok: str, stage: int, comfort: float, weight: float) -> None:
        r = rows[tok]
        if r.get("valid"):
            vals = {name: float(r[f"epdms_{name}"]) for name in SUBSCORES}
            vals["multiplicative_metrics_prod"] = float(r["epdms_multiplicative_metrics_prod"])
            vals["two_frame_extended_comfort"] = comfort
            vals["score"] = final_score(vals, comfort)
        else:
            vals = dict.fromkeys((*SUBSCORES, "multiplicative_metrics_prod", "two_frame_extended_comfort", "score"), 0.0)
        table[tok] = {"token": tok, "stage": stage, "weight": weight, "valid": bool(r.get("valid")), **vals}

    for now, prev, pairs in two.mapping:
        missing = [t for t in (now, prev, *[x for p in pairs for x in p]) if t not in rows]
        if missing:
            raise NavsafeError(f"two-stage mapping: {len(missing)} tokens were not scored (e.g. {missing[0]})")
        comfort = ec(now, prev)
        put(now, 1, comfort, 1.0)
        put(prev, 1, comfort, 1.0)
        for frame, idx in ((now, 0), (prev, 1)):
            syn = [p[idx] for p in pairs]
            r = rows[frame]
            end = (end_point_xy(np.asarray(r["poses"]), caches[frame].initial_state)
                   if r.get("valid") and r.get("poses") is not None else None)
            starts = np.array([caches[t].initial_state[:2] for t in syn])
            for t, w in zip(syn, gaussian_weights(end, starts), strict=True):
                table.setdefault(t, {})["weight"] = float(w)
        for syn_now, syn_prev in pairs:
            comfort = ec(syn_now, syn_prev)
            for t in (syn_now, syn_prev):
                weight = table.get(t, {}).get("weight", 1.0)
                put(t, 2, comfort, weight)
    tokens = pd.DataFrame(list(table.values())).set_index("token")
    groups, stage1, stage2 = [], [], []

    def wmean(toks: list[str]) -> pd.Series:
        sub = tokens.loc[toks]
        w = sub["weight"].to_numpy()
        return pd.Series((sub[list(SCORE_COLUMNS)].to_numpy() * w[:, None]).sum(axis=0) / w.sum(), index=SCORE_COLUMNS)

    for now, prev, pairs in two.mapping:
        g1s1, g1s2 = wmean([now]), wmean([p[0] for p in pairs])
        g2s1, g2s2 = wmean([prev]), wmean([p[1] for p in pairs])
        stage1 += [g1s1, g2s1]
        stage2 += [g1s2, g2s2]
        avg = (g1s1 * g1s2 + g2s1 * g2s2) / 2
        groups.append({"now": now, "prev": prev, "stage_one_now": g1s1["score"], "stage_two_now": g1s2["score"],
                       "stage_one_prev": g2s1["score"], "stage_two_prev": g2s2["score"],
                       **{f"combined_{c}": float(avg[c]) for c in SCORE_COLUMNS}})
    combined = pd.DataFrame([{c: g[f"combined_{c}"] for c in SCORE_COLUMNS} for g in groups]).mean()
    summary = {"extended_pdm_score_combined": float(combined["score"]),
               "combined": {c: float(combined[c]) for c in SCORE_COLUMNS},
               "stage_one": {c: float(v) for c, v in pd.DataFrame(stage1).mean().items()},
               "stage_two": {c: float(v) for c, v in pd.DataFrame(stage2).mean().items()},
               "n_mappings": len(two.mapping), "n_second_stage_scenes": len(two.second_stage_tokens)}
    return tokens.reset_index(), pd.DataFrame(groups), summary


def evaluate_two_stage(config, two_stage_path: str | Path, out_dir: str | Path, workers: int = 1,
                       backend: str = "process", categories: dict[str, str] | None = None, overwrite: bool = False,
                       progress=None, cache_progress=None, warn=None) -> TwoStageResult:
    """Both stages as two ``navsafe eval`` runs (``OUT/stage_one``, ``OUT/stage_two``; resumable), then the
    aggregate (``OUT/two_stage_summary.json``, ``two_stage_groups.parquet``, ``two_stage_tokens.parquet``)."""
    from navsafe.data.two_stage import SYNTHETIC_SPLIT, read_two_stage
    from navsafe.evaluate.results import read_trajectories, write_json
    from navsafe.evaluate.run import evaluate
    from navsafe.pdms.cache_store import MetricCacheStore

    two = read_two_stage(two_stage_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    first_filter, second_filter = two.first_stage_filter_path(), two.second_stage_filter_path()
    if not (first_filter.is_file() and second_filter.is_file()):
        # a mapping without navsafe's filters beside it (NAVSIM's own navhard-style file): filters of its tokens
        from navsafe.data.scene_filter import SceneFilter, write_scene_filter

        first_filter, second_filter = out / "stage_one_filter.yaml", out / "stage_two_filter.yaml"
        write_scene_filter(first_filter, SceneFilter(frame_interval=1, tokens=two.first_stage_tokens))
        write_scene_filter(second_filter, SceneFilter(frame_interval=1, tokens=two.second_stage_tokens))
    first = replace(config, scene_filter=str(first_filter), score="epdms")
    second = replace(config, split=SYNTHETIC_SPLIT, scene_filter=str(second_filter), score="epdms")
    r1 = evaluate(first, out / "stage_one", workers=workers, backend=backend, categories=categories,
                  overwrite=overwrite, progress=progress, cache_progress=cache_progress, warn=warn)
    r2 = evaluate(second, out / "stage_two", workers=workers, backend=backend, categories=None, overwrite=overwrite,
                  progress=progress, cache_progress=cache_progress, warn=warn)
    rows: dict[str, dict[str, Any]] = {}
    caches = {}
    for res in (r1, r2):
        poses = read_trajectories(res.run_dir)
        store = MetricCacheStore(res.manifest["metric_cache"])
        for rec in res.results.to_dict("records"):
            rec["poses"] = poses.get(rec["token"])
            rows[rec["token"]] = rec
            caches[rec["token"]] = store.load(rec["token"])
    tokens, groups, summary = aggregate_two_stage(two, rows, caches)
    summary.update(agent=config.agent, mapping=str(two_stage_path), synthetic=bool(r1.manifest["synthetic"]),
                   data_label=r1.manifest["data_label"])
    cat_table = None
    if categories is not None:
        from navsafe.categories import normalise

        g = groups.assign(category=groups["now"].map(lambda t: normalise(categories.get(t))))
        cat_table = g.groupby("category")["combined_score"].agg(["mean", "count"]).rename(
            columns={"mean": "epdms_two_stage", "count": "n_mappings"})
        cat_table.loc["overall"] = [float(groups["combined_score"].mean()), len(groups)]
        summary["per_category"] = {str(k): {"epdms_two_stage": float(v["epdms_two_stage"]),
                                            "n_mappings": int(v["n_mappings"])} for k, v in cat_table.iterrows()}
    tokens.to_parquet(out / "two_stage_tokens.parquet")
    groups.to_parquet(out / "two_stage_groups.parquet")
    write_json(out / "two_stage_summary.json", summary)
    return TwoStageResult(out, summary, groups, tokens, cat_table)
