"""``evaluate``: run an agent over a split and score every token with NAVSIM v1.1's PDMS.

Steps: index the split (scene filter), build the missing metric caches (agent-agnostic,
reused across runs), run the agent on every token not yet in the run's journal, score each
trajectory against its cache, append the row to the journal, and at the end write the
per-token Parquet table, the manifest and (given categories) the per-category tables.

Invalid tokens (agent returned None / NaN / inf / a wrong shape or dtype, the agent raised, its
worker process died twice) are rows with ``valid = False`` and the reason. NAVSIM drops them from
its average; our tables score them 0 and show their count (``invalid_as_zero``).

Infrastructure failures are not results: a metric cache that cannot be built, a log or sensor
file that cannot be read, a cache of other data, scoring that fails on a valid trajectory. The run
stops with :class:`EvalInfrastructureError` naming the cause, journals nothing for that token,
and the next run retries it (finished tokens are kept).
"""

from __future__ import annotations

import math
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from navsafe import __version__
from navsafe.errors import NavsafeError
from navsafe.evaluate.results import (
    JOURNAL,
    MANIFEST,
    POSES_KEY,
    RESULTS,
    SUBSCORES,
    TRAJECTORIES,
    Journal,
    git_hash,
    invalid_row,
    rows_to_table,
    stable_hash,
    trajectories_table,
    write_json,
    write_table,
)

ProgressCallback = Callable[[int, int, str], None]


class EvalInfrastructureError(OSError):
    """Maps, caches, logs or the scorer failed: no score was recorded; fix the cause and rerun."""


class EvalInputError(NavsafeError):
    """Bad input to a run (nothing selected, an agent that cannot start); one line, exit 1."""


#: the key a worker's result carries instead of a row when data or scorer failed (not the agent)
INFRASTRUCTURE_ERROR = "_infrastructure_error"
#: what ``--score`` accepts: NAVSIM v1.1's PDMS, or NAVSIM v2's EPDMS beside it
SCORES = ("pdms", "epdms")


@dataclass(frozen=True)
class EvalConfig:
    """Everything that decides a run's numbers; hashed into the manifest and the journal."""

    agent: str
    data_root: str
    split: str = "test"
    scene_filter: str | None = None
    maps_root: str | None = None
    cache_dir: str | None = None
    agent_kwargs: dict = field(default_factory=dict)
    #: ``pdms`` (NAVSIM v1.1, the default) or ``epdms`` (NAVSIM v2's Extended PDM Score as well)
    score: str = "pdms"

    def __post_init__(self) -> None:
        if self.score not in SCORES:
            raise EvalInputError(f"--score must be one of {', '.join(SCORES)}, got {self.score!r}")

    def identity(self) -> dict[str, Any]:
        """What a resumed run must share with the original (paths excluded, contents included)."""
        from navsafe.data.scene_filter import read_scene_filter
        from navsafe.pdms.config import DEFAULT_CONFIG

        sf = read_scene_filter(self.scene_filter).to_dict() if self.scene_filter else None
        out = {"agent": self.agent, "agent_kwargs": self.agent_kwargs, "split": self.split,
               "scene_filter": sf, "pdms_config": DEFAULT_CONFIG.config_hash(), "navsafe": __version__}
        if self.score != "pdms":  # a PDMS run keeps the identity (and resumes) it had before --score
            from navsafe.pdms.epdms import DEFAULT_EPDMS

            out.update(score=self.score, epdms_config=DEFAULT_EPDMS.config_hash())
        return out


# ---------------------------------------------------------------------------- worker state
_STATE: dict[str, Any] = {}
#: the agent :func:`evaluate` built and initialised to fail fast, with its config: a worker in
#: this process (the sequential backend) or forked from it takes it instead of building another
_PREPARED: dict[str, Any] = {}


def _init_worker(config: EvalConfig) -> None:
    # in the run's own process (one worker) the agent and the input digests of the up-front pass
    # are reused: built once, digests computed once a token; a pool's worker makes its own
    same = _PREPARED.get("config") == config
    _STATE["evaluator"] = TokenEvaluator(config, agent=_PREPARED.get("agent") if same else None,
                                         digests=_PREPARED.get("digests") if same else None)


class TokenEvaluator:
    """The per-token body of ``navsafe eval``: one token's agent input (and scene, for an agent that
    asks for it), the agent's trajectory, validation, scoring against the token's metric cache, and
    the result row. Built once per worker; :meth:`evaluate` is what every token costs.

    Args:
        config: the run's :class:`EvalConfig` (its ``cache_dir`` must hold the tokens' caches).
        agent: an initialised agent to use (default: :func:`start_agent` of ``config``).
        digests: token -> input digest already computed (default: computed per token).
    """

    def __init__(self, config: EvalConfig, agent: Any = None, digests: dict[str, str] | None = None):
        from navsafe.pdms.api import limit_blas_for_process

        limit_blas_for_process()
        from navsafe.data.loader import SceneLoader
        from navsafe.data.scene_filter import read_scene_filter
        from navsafe.pdms.cache_store import MetricCacheStore

        if config.cache_dir is None:
            raise EvalInputError("TokenEvaluator needs config.cache_dir (the folder of the metric caches)")
        sf = read_scene_filter(config.scene_filter) if config.scene_filter else None
        self.config = config
        self.agent = agent if agent is not None else start_agent(config)
        self.store = MetricCacheStore(config.cache_dir)
        self.digests = dict(digests or {})
        self.loader = SceneLoader(config.data_root, config.split, sf, maps_root=config.maps_root,
                                  sensor_config=self.agent.get_sensor_config())

    def evaluate(self, token: str) -> dict[str, Any]:
        """One token's result row (``valid`` False with the reason when the agent failed), or
        ``{"token", INFRASTRUCTURE_ERROR: reason}`` when the data or the scorer failed (an agent's
        failure is that token's result; the data's or the scorer's is not a row)."""
        from navsafe.evaluate.validate import InvalidAgentOutput, trajectory_poses
        from navsafe.pdms.api import score_trajectories

        loader, agent, store = self.loader, self.agent, self.store
        log_name = loader.log_of(token)
        try:
            inputs = self.digests.get(token) or store.inputs_of(loader, token)
            if not store.has(token, inputs):
                return _infrastructure(token, f"no metric cache built from this data ({store.failures().get(token) or 'missing or stale'})")
            agent_input = loader.agent_input(token)
            scene = loader.load(token) if getattr(agent, "requires_scene", False) else None
        except Exception as exc:  # noqa: BLE001 - logs, sensors, maps: not the agent's fault
            return _infrastructure(token, f"reading the scene failed: {type(exc).__name__}: {exc}")
        try:
            if scene is not None:
                output = agent.compute_trajectory(agent_input, scene)
            else:
                output = agent.compute_trajectory(agent_input)
        except Exception as exc:  # noqa: BLE001 - an agent's failure is that token's result
            return invalid_row(token, log_name, f"agent raised {type(exc).__name__}: {exc}")
        try:
            poses = trajectory_poses(output)
        except InvalidAgentOutput as exc:
            return invalid_row(token, log_name, f"invalid agent output: {exc}")
        try:
            cache = store.load(token, inputs)
            context = cache.scoring_context()
            scores = score_trajectories(poses[None], context).iloc[0]
            v2 = epdms_row(poses, cache, context.map_context) if self.config.score == "epdms" else {}
        except Exception as exc:  # noqa: BLE001 - the scorer failing on a valid trajectory is ours
            tb = traceback.format_exception_only(type(exc), exc)[-1].strip()
            return _infrastructure(token, f"scoring failed: {tb}")
        row = {"token": token, "log_name": log_name, "valid": True, "error": None,
               "pdms": float(scores["score"]), "progress_raw_m": float(scores.get("progress_raw_m", math.nan))}
        for name in SUBSCORES:
            row[name] = float(scores[name])
        row.update(v2)
        row.update(agent_extras(agent))
        row[POSES_KEY] = poses.tolist()
        return row


def epdms_row(poses, cache, map_context=None) -> dict[str, float]:
    """NAVSIM v2's first-stage columns of one token (``epdms_<subscore>``, ``epdms_without_ec``); EC and the
    final ``epdms`` need the previous frame's rollout and are added after the run (:func:`add_extended_comfort`)."""
    from navsafe.pdms.epdms import SUBSCORES as V2_SUBSCORES
    from navsafe.pdms.epdms import EPDMSContext, first_stage_rows

    rows, _ = first_stage_rows(poses[None], EPDMSContext.from_cache(cache, map_context=map_context))
    first = rows[0]
    out = {f"epdms_{name}": float(first[name]) for name in V2_SUBSCORES}
    out["epdms_multiplicative_metrics_prod"] = float(first["multiplicative_metrics_prod"])
    out["epdms_without_ec"] = float(first["epdms_without_ec"])
    return out


def add_extended_comfort(rows: list[dict[str, Any]], store, digests: dict[str, str]) -> None:
    """Two-frame extended comfort and the final ``epdms`` of every valid row, in place (NAVSIM v2's one-stage
    aggregation: a token's rollout against the rollout of the scored token 0.5 s before it in its log;
    without one, EC is NaN and its weight is left out)."""
    import numpy as np

    from navsafe.pdms.epdms import SUBSCORES as V2_SUBSCORES
    from navsafe.pdms.epdms import EPDMSContext, adjacent_previous, final_score, simulate_v2, two_frame_extended_comfort
    from navsafe.pdms.metric_cache import read_metadata

    valid = [r for r in rows if r.get("valid") and r.get(POSES_KEY) is not None and "epdms_without_ec" in r]
    heads = {r["token"]: read_metadata(store.path(r["token"])) for r in valid}  # log and time: the header only
    prev = adjacent_previous([r["token"] for r in valid], [heads[r["token"]]["log_name"] for r in valid],
                             [int(heads[r["token"]]["timestamp_us"]) for r in valid])
    needed = set(prev) | {p for p, _ in prev.values()}
    states = {}
    for r in valid:
        if r["token"] in needed:
            ctx = EPDMSContext.from_cache(store.load(r["token"], digests.get(r["token"])))
            states[r["token"]] = simulate_v2(np.asarray(r[POSES_KEY])[None], ctx)[0][1]
    for r in valid:
        tok = r["token"]
        ec = (two_frame_extended_comfort(states[tok], states[prev[tok][0]], prev[tok][1]) if tok in prev
              else math.nan)
        first = {name: r[f"epdms_{name}"] for name in V2_SUBSCORES}
        first["multiplicative_metrics_prod"] = r["epdms_multiplicative_metrics_prod"]
        r["epdms_two_frame_extended_comfort"] = ec
        r["epdms"] = final_score(first, ec)


def start_agent(config: EvalConfig):
    """The run's agent, initialised; a failure is one line naming the agent (:class:`EvalInputError`)."""
    from navsafe.agents import load_agent

    agent = load_agent(config.agent, **config.agent_kwargs)
    try:
        agent.initialize()
    except Exception as exc:  # noqa: BLE001 - whatever an agent raises, the user gets one line
        raise EvalInputError(f"agent {config.agent}: initialize() raised {type(exc).__name__}: {exc}") from None
    return agent


def _infrastructure(token: str, reason: str) -> dict[str, Any]:
    return {"token": token, INFRASTRUCTURE_ERROR: reason}


def _evaluate_token(token: str) -> dict[str, Any]:
    """One token in a worker (:meth:`TokenEvaluator.evaluate` of the worker's evaluator)."""
    return _STATE["evaluator"].evaluate(token)


def agent_extras(agent: Any) -> dict[str, float]:
    """What the agent said about its last answer (its optional ``last_extras`` mapping of name to
    number, e.g. its uncertainty), as ``agent_<name>`` columns of the results."""
    extras = getattr(agent, "last_extras", None)
    if not isinstance(extras, dict):
        return {}
    out = {}
    for key, value in extras.items():
        try:
            out[f"agent_{key}"] = float(value)
        except (TypeError, ValueError):
            continue  # a non-number is not a column
    return out


# --------------------------------------------------------------------------------- the run
@dataclass
class EvalResult:
    run_dir: Path
    results: Any  # pandas DataFrame
    manifest: dict
    category_table: Any | None = None


def evaluate(config: EvalConfig, out_dir: str | Path, workers: int = 1, backend: str = "process",
             categories: dict[str, str] | None = None, overwrite: bool = False,
             progress: ProgressCallback | None = None, cache_progress: ProgressCallback | None = None,
             warn: Callable[[str], None] | None = None) -> EvalResult:
    """Evaluate ``config.agent``; resumable: a re-run with the same config skips finished tokens.

    Raises:
        EvalInputError: the split selects no token, or the agent cannot start.
        EvalInfrastructureError: caches, logs, maps or the scorer failed (nothing journaled for the
            failing tokens; rerun once fixed).
    ``warn(message)`` hears of tokens or logs the scene filter lists but the split lacks."""
    import pyarrow.parquet as pq

    from navsafe.data.loader import SceneLoader
    from navsafe.data.root import DataRoot
    from navsafe.data.scene_filter import read_scene_filter
    from navsafe.evaluate.categories import category_table
    from navsafe.parallel import map_tokens
    from navsafe.pdms.cache_store import MetricCacheStore

    out = Path(out_dir)
    if config.cache_dir is None:
        config = EvalConfig(**{**config.__dict__, "cache_dir": str(default_cache_dir(config.data_root, out))})
    out.mkdir(parents=True, exist_ok=True)
    identity = config.identity()
    config_hash = stable_hash(identity)
    if overwrite:
        for name in (JOURNAL, RESULTS, MANIFEST, TRAJECTORIES):
            (out / name).unlink(missing_ok=True)
    journal = Journal(out / JOURNAL, config_hash)
    done = journal.load()
    started = time.time()
    sf = read_scene_filter(config.scene_filter) if config.scene_filter else None
    loader = SceneLoader(config.data_root, config.split, sf, maps_root=config.maps_root)
    for message in loader.filter_warnings():
        if warn is not None:
            warn(message)
    tokens = loader.tokens()
    if not tokens:
        where = f" with scene filter {config.scene_filter}" if config.scene_filter else ""
        raise EvalInputError(f"split '{config.split}' of {config.data_root}{where} selects 0 tokens: nothing to evaluate")
    if workers < 1:
        raise EvalInputError(f"--workers must be >= 1, got {workers}")
    todo = [t for t in tokens if t not in done]
    if todo:  # fail fast, here, before any work is spread; a finished run (all resumed) starts no agent
        _PREPARED.update(config=config, agent=start_agent(config))
    store = MetricCacheStore(config.cache_dir)
    digests = {t: store.inputs_of(loader, t) for t in todo}
    _PREPARED["digests"] = digests
    missing = [t for t in todo if not store.has(t, digests[t])]
    if missing and loader.maps_root is None:
        from navsafe.data.loader import DataRootError

        raise DataRootError(f"{len(missing)} tokens need a metric cache, which needs the nuPlan maps: pass "
                            "--maps-root or set NUPLAN_MAPS_ROOT (or put them in DATA_ROOT/maps)")
    t_cache = time.perf_counter()
    if missing:
        report = store.build(loader, missing, workers=workers, backend=backend, progress=cache_progress, force=True)
        if report.failed:
            token, reason = next(iter(report.failed.items()))
            raise EvalInfrastructureError(
                f"{report.n_failed} of {len(missing)} metric caches could not be built (first: token {token}: "
                f"{reason}); nothing was scored for them; fix the cause and run again")
    cache_s = time.perf_counter() - t_cache
    t_eval = time.perf_counter()
    if todo:
        from navsafe.parallel import map_tokens

        finished = map_tokens(_evaluate_token, todo, backend=backend, workers=workers, initializer=_init_worker,
                              initargs=(config,),
                              on_crash=lambda token, reason: invalid_row(token, loader.log_of(token), reason))
        failed = journal.record_all(finished, done, INFRASTRUCTURE_ERROR, progress, len(todo))
        if failed:
            token, reason = failed[0]["token"], failed[0][INFRASTRUCTURE_ERROR]
            raise EvalInfrastructureError(
                f"{len(failed)} of {len(todo)} tokens could not be scored (first: token {token}: {reason}); "
                f"nothing was recorded for them, {len(todo) - len(failed)} others are in {journal.path}; "
                "fix the cause and run again")
    eval_s = time.perf_counter() - t_eval
    _PREPARED.clear()  # the run's agent is not kept past the run
    rows = [done[t] for t in tokens]
    if config.score == "epdms":
        add_extended_comfort(rows, store, {**digests, **{t: store.inputs_of(loader, t) for t in tokens if t not in digests}})
    table = rows_to_table(rows)
    write_table(out / RESULTS, table)
    write_table(out / TRAJECTORIES, trajectories_table(rows))
    results = pq.read_table(out / RESULTS).to_pandas()
    label = DataRoot(config.data_root).synthetic_label()
    manifest = {
        "navsafe_version": __version__, "git_hash": git_hash(), "config_hash": config_hash, "config": identity,
        "agent": config.agent, "split": config.split, "scene_filter": config.scene_filter,
        "data_root": str(Path(config.data_root).resolve()), "data_label": label or "real (not synthetic)",
        "synthetic": label is not None, "metric_cache": str(Path(config.cache_dir).resolve()),
        "n_scenes": len(tokens), "n_valid": int(results["valid"].sum()), "n_failed": int((~results["valid"]).sum()),
        "n_resumed": len(tokens) - len(todo), "pdms_mean_invalid_as_zero": float(results["pdms"].fillna(0.0).mean()) if len(results) else None,
        "pdms_mean_navsim": float(results.loc[results["valid"], "pdms"].mean()) if results["valid"].any() else None,
        "timing_s": {"metric_cache": cache_s, "evaluation": eval_s, "wall": time.time() - started},
        "score": config.score,
        "epdms_mean_invalid_as_zero": (float(results["epdms"].fillna(0.0).mean())
                                       if config.score == "epdms" and len(results) else None),
        "backend": backend, "workers": workers,
    }
    cat_table = None
    if categories is not None:
        cat_table = category_table(results, categories)
        from navsafe.evaluate.categories import to_csv, to_markdown

        (out / "categories.md").write_text(to_markdown(cat_table, title=f"{config.agent} per category", note=label))
        to_csv(cat_table, out / "categories.csv")
        if config.score == "epdms":
            from navsafe.evaluate.categories import EPDMS_TABLE_COLUMNS

            v2_table = category_table(results, categories, columns=EPDMS_TABLE_COLUMNS)
            (out / "categories_epdms.md").write_text(
                to_markdown(v2_table, title=f"{config.agent} per category, NAVSIM v2 EPDMS (one stage)", note=label))
            to_csv(v2_table, out / "categories_epdms.csv")
        manifest["categories"] = {"n_categories": int(len(cat_table) - 1)}
    write_json(out / MANIFEST, manifest)
    return EvalResult(out, results, manifest, cat_table)


def default_cache_dir(data_root: str | Path, out_dir: str | Path) -> Path:
    """Where a run keeps its metric caches when none is given: the data root's own
    ``metric_cache/`` when it has one (an embedded world keeps the caches its split filtering
    built), else ``metric_cache/`` beside the run folder."""
    from navsafe.data.root import METRIC_CACHE_DIR, DataRoot

    root = DataRoot(data_root)
    if root.has_metric_cache():
        return root.metric_cache_dir
    return Path(out_dir).parent / METRIC_CACHE_DIR


def world_categories(data_root: str | Path) -> dict[str, str] | None:
    """The token -> category mapping of an embedded world, if ``data_root`` is one
    (:meth:`navsafe.data.root.DataRoot.token_categories`)."""
    from navsafe.data.root import DataRoot

    return DataRoot(data_root).token_categories()
