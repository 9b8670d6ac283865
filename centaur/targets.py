"""PDMS distillation targets: every vocabulary trajectory of every token of a split, scored.

For token n and vocabulary trajectory k the target row is NAVSIM v1.1's subscores and PDMS of that
trajectory submitted alone: the PDMS of ``navsafe.pdms.score_trajectories`` on the token's metric cache
(the one ``navsafe eval`` uses), the 40-pose 10 Hz trajectory interpolated and tracked as NAVSIM does a
trajectory of that sampling, EP normalised pairwise against the PDM-Closed reference. So
``targets[n, k, PDMS]`` is the PDMS ``navsafe eval`` would report for trajectory k on token n. Each worker
scores with one :class:`~navsafe.pdms.vocabulary_scorer.VocabularyScorer`, which does the interpolation
and the tracker's fits once for the whole vocabulary (at the origin) instead of once per token
(trajectories braking to a standstill excepted): the same subscores, EP and PDMS within ~4e-10 (that
module's docstring says how close, measured).

Layout of a targets folder::

    manifest.json           vocabulary (name, sha256, K), scorer (navsafe version, PDMS config
                            hash), split, scene filter, data root, tokens, timing
    journal.jsonl           one line per finished token (best index, best PDMS, share >= 0.8)
    parts/<log>/<token>.npz per token: ``discrete`` uint8 (K, 5) = 2 x (NC, DAC, DDC, TTC, C)
                            (each takes 0, 0.5 or 1) and ``continuous`` uint16 (K, 2) =
                            round(65535 x (EP, PDMS)) (error <= 7.7e-6); 9 bytes per trajectory
    vocab_average.npy       (K, 7) float32: each trajectory's mean over the split's tokens
    oracle.parquet          per token: the best trajectory and its PDMS (a scoring planner's ceiling)

Every part is written to a temporary file and renamed, and the journal line follows it, so a killed
run resumes with the tokens it had not finished. :class:`Targets` reads a folder back.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from navsafe import __version__
from navsafe.errors import NavsafeError

#: the target columns, in the order of the ``(K, 7)`` arrays
COLUMNS = ("NC", "DAC", "DDC", "TTC", "EP", "C", "PDMS")
#: the result columns of ``navsafe.pdms.score_trajectories`` they come from
SCORE_COLUMNS = ("no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
                 "time_to_collision_within_bound", "ego_progress", "comfort", "score")
DISCRETE = (0, 1, 2, 3, 5)  # NC, DAC, DDC, TTC, C: values in {0, 0.5, 1}
CONTINUOUS = (4, 6)  # EP, PDMS: in [0, 1]
QUANT = 65535.0
FORMAT_VERSION = 1
JOURNAL = "journal.jsonl"
MANIFEST = "manifest.json"
FAILURE = "_infrastructure_error"
#: how the trajectories are scored (part of a folder's identity: parts of another scoring path are not mixed in)
SCORING = ("navsafe.pdms.vocabulary_scorer.VocabularyScorer/1 (interpolation and tracker fits once, at the origin; "
           "trajectories braking to a standstill per token)")
#: the PDMS a trajectory needs to count as good (the share per token measures difficulty)
GOOD_PDMS = 0.8


class TargetsError(NavsafeError):
    """A targets folder or run that cannot be used (one line)."""


def encode(scores: np.ndarray) -> dict[str, np.ndarray]:
    """``(K, 7)`` floats (:data:`COLUMNS`) -> the compact per-token arrays."""
    s = np.asarray(scores, dtype=np.float64)
    disc = s[:, DISCRETE] * 2.0
    if not np.allclose(disc, np.rint(disc), atol=1e-9) or disc.min() < 0 or disc.max() > 2:
        raise TargetsError("a discrete subscore (NC, DAC, DDC, TTC, C) is not one of 0, 0.5, 1")
    cont = s[:, CONTINUOUS]
    if cont.min() < -1e-9 or cont.max() > 1 + 1e-9:
        raise TargetsError("EP or PDMS outside [0, 1]")
    return {"discrete": np.rint(disc).astype(np.uint8),
            "continuous": np.rint(np.clip(cont, 0.0, 1.0) * QUANT).astype(np.uint16)}


def decode(discrete: np.ndarray, continuous: np.ndarray) -> np.ndarray:
    """The compact arrays -> ``(K, 7)`` float32 in :data:`COLUMNS` order."""
    out = np.empty((len(discrete), len(COLUMNS)), dtype=np.float32)
    out[:, DISCRETE] = discrete.astype(np.float32) / 2.0
    out[:, CONTINUOUS] = continuous.astype(np.float32) / QUANT
    return out


def part_path(out_dir: Path, log_name: str, token: str) -> Path:
    return Path(out_dir) / "parts" / log_name / f"{token}.npz"


def write_part(path: Path, scores: np.ndarray) -> None:
    """One token's targets, atomically (temporary file in the same folder, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with tmp.open("wb") as fh:
        np.savez(fh, **encode(scores))
    tmp.replace(path)


def read_part(path: Path) -> np.ndarray:
    return decode(*read_part_encoded(path))


def read_part_encoded(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """One token's compact arrays ``(discrete (K, 5) uint8, continuous (K, 2) uint16)`` (see :func:`decode`)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return z["discrete"], z["continuous"]
    except (OSError, ValueError, KeyError, EOFError) as exc:
        raise TargetsError(f"{path}: unreadable targets part ({type(exc).__name__}: {exc}); delete it and "
                           "run `navsafe centaur targets` again to rebuild it") from None


# ----------------------------------------------------------------------------- the workers
_STATE: dict[str, Any] = {}


@dataclass(frozen=True)
class TargetsConfig:
    data_root: str
    split: str
    vocab: str
    out_dir: str
    cache_dir: str
    scene_filter: str | None = None
    maps_root: str | None = None

    def loader(self):
        from navsafe.data.loader import SceneLoader
        from navsafe.data.scene_filter import read_scene_filter

        sf = read_scene_filter(self.scene_filter) if self.scene_filter else None
        return SceneLoader(self.data_root, self.split, sf, maps_root=self.maps_root)


def _init_worker(config: TargetsConfig) -> None:
    from navsafe.pdms.api import limit_blas_for_process

    limit_blas_for_process()
    from navsafe.pdms.cache_store import MetricCacheStore
    from navsafe.pdms.vocabulary_scorer import VocabularyScorer
    from navsafe.vocab import load_vocabulary

    vocab = load_vocabulary(config.vocab)
    _STATE.update(config=config, loader=config.loader(), store=MetricCacheStore(config.cache_dir),
                  scorer=VocabularyScorer(np.asarray(vocab.poses, dtype=np.float64), vocab.interval_s))


def score_token(token: str) -> np.ndarray:
    """``(K, 7)`` float64 targets of one token (worker state set by :func:`_init_worker`): the worker's
    :class:`~navsafe.pdms.vocabulary_scorer.VocabularyScorer` on the token's metric cache."""
    loader, store = _STATE["loader"], _STATE["store"]
    ctx = store.load(token, store.inputs_of(loader, token)).scoring_context()
    table = _STATE["scorer"].score(ctx)
    return table[list(SCORE_COLUMNS)].to_numpy(dtype=np.float64)


def _target_token(token: str) -> dict[str, Any]:
    config: TargetsConfig = _STATE["config"]
    loader = _STATE["loader"]
    try:
        log_name = loader.log_of(token)
        scores = score_token(token)
        write_part(part_path(Path(config.out_dir), log_name, token), scores)
    except Exception as exc:  # noqa: BLE001 - data, cache or scorer: not a result, the run stops
        return {"token": token, FAILURE: f"{type(exc).__name__}: {exc}"}
    pdms = scores[:, 6]
    best = int(np.argmax(pdms))
    return {"token": token, "log_name": log_name, "best_index": best, "best_pdms": float(pdms[best]),
            "share_good": float((pdms >= GOOD_PDMS).mean()), "mean_pdms": float(pdms.mean())}


# ----------------------------------------------------------------------------- the run
@dataclass
class TargetsReport:
    out_dir: Path
    n_tokens: int
    n_resumed: int
    seconds: float
    seconds_per_token: float | None


def compute_targets(config: TargetsConfig, workers: int = 1, backend: str = "process", overwrite: bool = False,
                    progress: Callable[[int, int, str], None] | None = None,
                    cache_progress: Callable[[int, int, str], None] | None = None,
                    warn: Callable[[str], None] | None = None) -> TargetsReport:
    """Score every vocabulary trajectory on every token of the split; resumable (see the module).

    Raises:
        TargetsError: the folder holds targets of another vocabulary, scorer or split, the split
            selects no token, or metric caches / scoring failed (nothing recorded for those tokens).
    """
    import shutil

    from navsafe.data.root import DataRoot
    from navsafe.evaluate.results import Journal, stable_hash, write_json
    from navsafe.parallel import map_tokens
    from navsafe.pdms.cache_store import MetricCacheStore
    from navsafe.pdms.metric_cache import cache_config_hash
    from navsafe.vocab import load_vocabulary

    out = Path(config.out_dir)
    vocab = load_vocabulary(config.vocab)
    if workers < 1:
        raise TargetsError(f"--workers must be >= 1, got {workers}")
    identity = {"format": FORMAT_VERSION, "vocab_sha256": vocab.sha256, "navsafe_version": __version__,
                "pdms_config_hash": cache_config_hash(), "scoring": SCORING, "split": config.split,
                "data_root": str(Path(config.data_root).resolve()),
                "scene_filter": None if config.scene_filter is None else str(Path(config.scene_filter).resolve())}
    config_hash = stable_hash(identity)
    if overwrite and out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    journal = Journal(out / JOURNAL, config_hash)
    try:
        done = journal.load()
    except ValueError as exc:
        raise TargetsError(f"{exc}") from None
    loader = config.loader()
    for message in loader.filter_warnings():
        if warn is not None:
            warn(message)
    tokens = loader.tokens()
    if not tokens:
        raise TargetsError(f"split '{config.split}' of {config.data_root} selects 0 tokens: nothing to score")
    # a journaled token whose part file is gone is scored again
    done = {t: r for t, r in done.items() if part_path(out, r["log_name"], t).is_file()}
    todo = [t for t in tokens if t not in done]
    for stale in out.glob("parts/*/.*.tmp"):
        stale.unlink(missing_ok=True)
    store = MetricCacheStore(config.cache_dir)
    missing = [t for t in todo if not store.has(t, store.inputs_of(loader, t))]
    started = time.perf_counter()
    if missing:
        if loader.maps_root is None:
            raise TargetsError(f"{len(missing)} tokens need a metric cache, which needs the nuPlan maps: pass "
                               "--maps-root or set NUPLAN_MAPS_ROOT (or put them in DATA_ROOT/maps)")
        report = store.build(loader, missing, workers=workers, backend=backend, progress=cache_progress, force=True)
        if report.failed:
            token, reason = next(iter(report.failed.items()))
            raise TargetsError(f"{report.n_failed} of {len(missing)} metric caches could not be built (first: token "
                               f"{token}: {reason}); fix the cause and run again")
    t_score = time.perf_counter()
    if todo:
        rows = map_tokens(_target_token, todo, backend=backend, workers=workers, initializer=_init_worker,
                          initargs=(config,),
                          on_crash=lambda token, reason: {"token": token, FAILURE: reason})
        failed = journal.record_all(rows, done, FAILURE, progress, len(todo))
        if failed:
            raise TargetsError(f"{len(failed)} of {len(todo)} tokens could not be scored (first: token "
                               f"{failed[0]['token']}: {failed[0][FAILURE]}); nothing was recorded for them, "
                               "the others are kept; fix the cause and run again")
    score_s = time.perf_counter() - t_score
    _write_summaries(out, [done[t] for t in tokens], vocab.size)
    label = DataRoot(config.data_root).synthetic_label()
    write_json(out / MANIFEST, {
        **identity, "config_hash": config_hash, "vocab": vocab.name, "vocab_source": vocab.source,
        "vocab_size": vocab.size, "vocab_num_poses": vocab.num_poses, "vocab_interval_s": vocab.interval_s,
        "columns": list(COLUMNS), "encoding": "discrete uint8 = 2 x (NC, DAC, DDC, TTC, C); continuous uint16 = "
        "round(65535 x (EP, PDMS))", "tokens": tokens, "n_tokens": len(tokens),
        "data_label": label or "real (not synthetic)", "synthetic": label is not None,
        "metric_cache": str(Path(config.cache_dir).resolve()),
        "timing_s": {"metric_cache": t_score - started, "scoring": score_s, "tokens_scored": len(todo),
                     "per_token_per_worker": score_s * workers / len(todo) if todo else None},
        "backend": backend, "workers": workers,
    })
    return TargetsReport(out, len(tokens), len(tokens) - len(todo), time.perf_counter() - started,
                         score_s * workers / len(todo) if todo else None)


def _write_summaries(out: Path, rows: list[dict[str, Any]], k: int) -> None:
    import pandas as pd

    total = np.zeros((k, len(COLUMNS)), dtype=np.float64)
    for row in rows:
        total += read_part(part_path(out, row["log_name"], row["token"]))
    tmp = out / ".vocab_average.npy.tmp"
    with tmp.open("wb") as fh:
        np.save(fh, (total / max(len(rows), 1)).astype(np.float32), allow_pickle=False)
    tmp.replace(out / "vocab_average.npy")
    table = pd.DataFrame([{c: r[c] for c in ("token", "log_name", "best_index", "best_pdms", "share_good",
                                              "mean_pdms")} for r in rows])
    table.to_parquet(out / ".oracle.parquet.tmp", index=False)
    (out / ".oracle.parquet.tmp").replace(out / "oracle.parquet")


# ----------------------------------------------------------------------------- the reader
class Targets:
    """A finished targets folder: per-token ``(K, 7)`` arrays, the vocabulary average, the oracle."""

    def __init__(self, out_dir: str | Path) -> None:
        self.out_dir = Path(out_dir)
        path = self.out_dir / MANIFEST
        if not path.is_file():
            raise TargetsError(f"{path}: no targets manifest (not a targets folder, or its run has not finished)")
        self.manifest = json.loads(path.read_text())
        if self.manifest.get("format") != FORMAT_VERSION:
            raise TargetsError(f"{path}: targets format {self.manifest.get('format')}, this navsafe reads {FORMAT_VERSION}")
        import pandas as pd

        self.oracle = pd.read_parquet(self.out_dir / "oracle.parquet")
        self._log = dict(zip(self.oracle["token"], self.oracle["log_name"]))

    @property
    def tokens(self) -> list[str]:
        return list(self.manifest["tokens"])

    @property
    def vocab_sha256(self) -> str:
        return str(self.manifest["vocab_sha256"])

    def __contains__(self, token: object) -> bool:
        return token in self._log

    def load(self, token: str) -> np.ndarray:
        """``(K, 7)`` float32 targets of ``token`` (columns :data:`COLUMNS`)."""
        if token not in self._log:
            raise TargetsError(f"token {token}: not in the targets of {self.out_dir}")
        return read_part(part_path(self.out_dir, self._log[token], token))

    def load_encoded(self, token: str) -> tuple[np.ndarray, np.ndarray]:
        """The compact arrays of ``token`` (:func:`decode` gives :meth:`load`'s floats): a ninth of the
        memory, for callers that keep many tokens in memory."""
        if token not in self._log:
            raise TargetsError(f"token {token}: not in the targets of {self.out_dir}")
        return read_part_encoded(part_path(self.out_dir, self._log[token], token))

    def average(self) -> np.ndarray:
        """``(K, 7)``: each vocabulary trajectory's mean target over the split."""
        return np.load(self.out_dir / "vocab_average.npy", allow_pickle=False)

    def average_pdms(self) -> np.ndarray:
        """``(K,)``: each vocabulary trajectory's mean PDMS over the split."""
        return self.average()[:, COLUMNS.index("PDMS")]


def config_from_options(data_root: Path | None, split: str, vocab: str, out: Path, scene_filter: Path | None,
                        maps_root: Path | None, cache: Path | None) -> TargetsConfig:
    """The run's config from CLI options; the metric caches default as ``navsafe eval``'s do."""
    from navsafe.data.loader import resolve_data_root
    from navsafe.evaluate.run import default_cache_dir

    root = resolve_data_root(data_root)
    cache_dir = cache if cache is not None else default_cache_dir(root, out / "run")
    return TargetsConfig(str(root), split, str(vocab), str(out), str(cache_dir),
                         None if scene_filter is None else str(scene_filter),
                         None if maps_root is None else str(maps_root))


__all__ = ["COLUMNS", "Targets", "TargetsConfig", "TargetsError", "compute_targets", "config_from_options",
           "decode", "encode", "score_token"]
