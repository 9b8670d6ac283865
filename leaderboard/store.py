"""Putting submissions on a board: scoring them on the board's split and keeping the entry.

A board is a folder (layout: :mod:`leaderboard.board`). Its split is a scene filter over a data
root (the embedded world's filtered navtest by default), fixed when the board is made; its
*split hash* is the sha256 of the sorted token list. Every entry records the split hash and the
scorer's config hash it was scored with. When a submission arrives and either has changed (other
data, another filter, a new PDMS version), the old entries are marked stale, not mixed in.

Submitting the same file (same sha256) under the same name and seed again does nothing.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from leaderboard.board import BOARD_FILE, CATEGORIES_FILE, ENTRIES, ENTRY_FILE, BoardError
from navsafe.errors import NavsafeError
from navsafe.user_files import read_json


@dataclass(frozen=True)
class SubmitResult:
    folder: Path
    name: str
    seed: int
    skipped: bool  # the same submission was on the board already
    pdms: float | None
    missing_tokens: int
    marked_stale: int


def _sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def split_tokens(data_root: Path, scene_filter: Path | None, split: str = "test") -> list[str]:
    from navsafe.data.loader import SceneLoader
    from navsafe.data.scene_filter import read_scene_filter

    sf = read_scene_filter(scene_filter) if scene_filter else None
    return SceneLoader(data_root, split, sf).tokens()


def default_filter(data_root: Path) -> Path | None:
    """The embedded world's filtered navtest, where there is one."""
    from navsafe.data.root import DataRoot

    candidate = DataRoot(data_root).filter_path("navtest")
    return candidate if candidate.is_file() else None


def board_info(data_root: Path, scene_filter: Path | None, categories: Path | None, name: str) -> tuple[dict, dict]:
    """What a board of this split is: its board.json content and token -> category map."""
    from navsafe import __version__
    from navsafe.categories import ORDINARY
    from navsafe.data.root import DataRoot
    from navsafe.evaluate.categories import read_category_map
    from navsafe.pdms.config import DEFAULT_CONFIG

    tokens = split_tokens(data_root, scene_filter)
    if not tokens:
        raise BoardError(f"the split of {data_root} with filter {scene_filter} holds no token")
    root = DataRoot(data_root)
    cats = read_category_map(categories) if categories else (root.token_categories() or {})
    cats = {t: cats.get(t, ORDINARY) for t in tokens}
    cat_bytes = "\n".join(f"{t},{c}" for t, c in sorted(cats.items())).encode()
    info = {
        "name": name, "data_root": str(Path(data_root).resolve()), "split": "test",
        "scene_filter": str(Path(scene_filter).resolve()) if scene_filter else None,
        "scene_filter_sha256": _sha256_bytes(Path(scene_filter).read_bytes()) if scene_filter else None,
        "split_hash": _sha256_bytes("\n".join(sorted(tokens)).encode()), "n_tokens": len(tokens),
        "categories_sha256": _sha256_bytes(cat_bytes), "pdms_config": DEFAULT_CONFIG.config_hash(),
        "navsafe_version": __version__, "synthetic_label": root.synthetic_label(),
        "categories_source": str(categories) if categories else "the world's manifest" if cats else None,
    }
    return info, cats


def _write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    tmp.replace(path)


def commit_board(board: Path, info: dict, cats: dict[str, str]) -> int:
    """Write the board's info (creating the board), after checking it against the one on disk: a
    changed split or scorer marks every entry scored on the old one stale. Returns how many
    entries went stale. Called only once a submission has passed its checks."""
    import pandas as pd

    board.mkdir(parents=True, exist_ok=True)
    old = json.loads((board / BOARD_FILE).read_text()) if (board / BOARD_FILE).is_file() else None
    stale = 0
    if old is not None:
        changed = [k for k in ("split_hash", "pdms_config", "categories_sha256") if old.get(k) != info.get(k)]
        if changed:
            for entry_file in (board / ENTRIES).glob(f"*/seed-*/{ENTRY_FILE}"):
                entry = json.loads(entry_file.read_text())
                reasons = [k for k in ("split_hash", "pdms_config") if entry.get(k) != info.get(k)]
                if reasons and not entry.get("stale"):
                    entry["stale"] = True
                    entry["stale_reason"] = f"scored with another {' and '.join(reasons)} than the board's now"
                    _write_json(entry_file, entry)
                    stale += 1
    _write_json(board / BOARD_FILE, info)
    pd.DataFrame({"token": list(cats), "category": list(cats.values())}).to_csv(board / CATEGORIES_FILE, index=False)
    return stale


def configuration(entry: dict[str, Any]) -> dict[str, Any]:
    """What must be the same for every seed of one entry: the kind of submission, the agent and its
    options, except options naming an existing file or folder (a checkpoint per seed differs by
    nature: ``checkpoint=models/hydra-s1``). Files of trajectories: the kind only."""
    kind = entry.get("kind")
    agent = entry.get("agent") if kind == "eval_run" else entry.get("source") if kind == "agent" else None
    kwargs = {k: v for k, v in (entry.get("agent_kwargs") or {}).items()
              if not (isinstance(v, str) and v and Path(v).exists())}
    return {"kind": "agent" if kind in ("agent", "eval_run") else kind, "agent": agent, "agent_kwargs": kwargs}


def _check_seed_configuration(board: Path, name: str, seeds: set[int], fields: dict[str, Any]) -> None:
    """Refuse a seed whose configuration differs from the entry's other seeds, naming the keys."""
    mine = configuration(fields)
    for other in sorted((board / ENTRIES / name).glob("seed-*/" + ENTRY_FILE)):
        try:
            old = json.loads(other.read_text())
        except (OSError, ValueError):
            continue
        if old.get("seed") in seeds or old.get("stale"):
            continue
        theirs = configuration(old)
        diff = [k for k in ("kind", "agent") if theirs[k] != mine[k]]
        keys = set(theirs["agent_kwargs"]) | set(mine["agent_kwargs"])
        diff += [f"agent_kwargs.{k}" for k in sorted(keys) if theirs["agent_kwargs"].get(k) != mine["agent_kwargs"].get(k)]
        if diff:
            shown = "; ".join(f"{k}: seed {old.get('seed')} has {_get(theirs, k)!r}, this one {_get(mine, k)!r}"
                              for k in diff[:4])
            raise BoardError(f"--name {name}: seeds of one entry share their configuration; {shown} (submit it under "
                             "another --name)")


def _get(config: dict[str, Any], key: str) -> Any:
    if key.startswith("agent_kwargs."):
        return config["agent_kwargs"].get(key.split(".", 1)[1])
    return config.get(key)


#: the longest entry name (a folder name on every file system, and a readable table cell)
MAX_NAME = 80


def check_name(name: str) -> str:
    """An entry name: plain (no path separator, no leading dot, no control character), at most
    :data:`MAX_NAME` characters."""
    if not name or "/" in name or "\\" in name or name.startswith(".") or name in ("..",):
        raise BoardError(f"--name {name!r}: give a plain name (no '/', no leading '.')")
    if len(name) > MAX_NAME or len(name.encode()) > 4 * MAX_NAME:
        raise BoardError(f"--name: {len(name)} characters, at most {MAX_NAME}")
    if any(not ch.isprintable() for ch in name):
        raise BoardError(f"--name {name!r}: holds a control character (a line break, a tab, ...)")
    return name


def _json_ready(fields: dict[str, Any], what: str) -> None:
    """Refuse entry fields JSON cannot hold (bytes, sets, arrays in a pickle's metadata), before
    anything is scored or stored."""
    try:
        json.dumps(fields, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        bad = next((k for k, v in fields.items() if not _dumps_ok(v)), "?")
        raise BoardError(f"{what}: field {bad!r} cannot be recorded ({exc}); give plain strings, numbers, lists "
                         "and dicts") from None


def _dumps_ok(value: Any) -> bool:
    try:
        json.dumps(value, allow_nan=False)
        return True
    except (TypeError, ValueError):
        return False


def _prepare(board: Path, data_root: Path, scene_filter: Path | None, categories: Path | None):
    """``(board, scene_filter, info, cats, staging)`` of a submission: the board's split (the data
    root's default filter when none is given), its info and categories, and a fresh staging folder
    beside the board (the caller removes it)."""
    import tempfile

    scene_filter = scene_filter or default_filter(data_root)
    info, cats = board_info(data_root, scene_filter, categories, Path(board).name)
    board = Path(board)
    board.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{board.name}.staging-", dir=board.parent))
    return board, scene_filter, info, cats, staging


def submit(board: Path, name: str, seed: int, data_root: Path, scene_filter: Path | None = None,
           file: Path | None = None, agent: str | None = None, agent_kwargs: dict[str, str] | None = None,
           categories: Path | None = None, allow_partial: bool = False, workers: int = 1,
           progress: Callable[[int, int, str], None] | None = None, run: Path | None = None,
           score: str = "pdms") -> list[SubmitResult]:
    """Score a submission (a file, or an agent run locally) on the board's split and keep it;
    or (``run``) take a finished ``navsafe eval`` run of exactly the board's split and scorer as it is.

    A NAVSIM pickle with several predictions gives one entry seed per prediction (``seed``,
    ``seed + 1``, ...). Atomic: everything is scored in a staging folder beside the board; only
    when every seed of the submission has been scored is the board written (its info, stale marks)
    and each new seed folder swapped in for the old one. A refused or failing submission changes
    nothing on the board. A file is read once: the copy that is validated is the one hashed and
    scored (``submission<suffix>`` in the entry folder).

    ``score="epdms"``: NAVSIM v2's EPDMS is scored too (``navsafe eval --score epdms``); a run submitted with
    ``--run`` brings it when it was scored with it, and is then re-scored for it as well."""

    from navsafe.evaluate.run import EvalConfig, evaluate

    if sum(x is not None for x in (file, agent, run)) != 1:
        raise BoardError("submit: give exactly one of FILE, --agent, --run")
    check_name(name)
    board, scene_filter, info, cats, staging = _prepare(board, data_root, scene_filter, categories)
    try:
        if run is not None:
            staged = _stage_run(board, staging, name, seed, Path(run), info, data_root, scene_filter, cats, workers)
            if staged.skipped:
                return [staged]
            marked = commit_board(board, info, cats)
            return [_swap_in(board, staging, staged, marked)]
        jobs: list[tuple[int, dict[str, Any], str, dict[str, str]]] = []  # seed, entry fields, agent, kwargs
        snapshot = None
        if file is not None:

            data = Path(file).read_bytes()  # once: validated, hashed and scored are the same bytes
            snapshot = staging / f"submission{Path(file).suffix}"
            snapshot.write_bytes(data)
            subs, report = _validate_copy(snapshot, Path(file), data_root, scene_filter, allow_partial)
            sha = _sha256_bytes(data)
            for i, sub in enumerate(subs):
                missing = sorted(set(cats) - set(sub.poses)) if allow_partial else []
                fields = {"kind": sub.format, "source": str(Path(file).resolve()), "submission_sha256": sha,
                          "metadata": sub.metadata, "missing_tokens": missing, "prediction": i,
                          "submission_copy": snapshot.name}
                _json_ready(fields, str(file))
                jobs.append((seed + i, fields, "leaderboard.replay:ReplayAgent",
                             {"file": str(snapshot), "prediction": str(i)}))
        else:
            kwargs = dict(agent_kwargs or {})
            sha = _sha256_bytes(json.dumps({"agent": agent, "kwargs": kwargs}, sort_keys=True).encode())
            fields = {"kind": "agent", "source": agent, "agent_kwargs": kwargs, "submission_sha256": sha,
                      "missing_tokens": []}
            _json_ready(fields, f"--agent {agent}")
            jobs.append((seed, fields, agent, kwargs))
        for _, fields, _, _ in jobs:
            _check_seed_configuration(board, name, {s for s, _, _, _ in jobs}, fields)
        staged_all: list[SubmitResult] = []
        for s, fields, agent_name, kwargs in jobs:
            entry_path = board / ENTRIES / name / f"seed-{s}" / ENTRY_FILE
            if entry_path.is_file():
                old = json.loads(entry_path.read_text())
                if (old.get("submission_sha256") == fields["submission_sha256"] and not old.get("stale")
                        and old.get("split_hash") == info["split_hash"]):
                    staged_all.append(SubmitResult(entry_path.parent, name, s, True, old.get("pdms"),
                                                   len(old.get("missing_tokens", [])), 0))
                    continue
            folder = staging / f"seed-{s}"
            t0 = time.time()
            res = evaluate(EvalConfig(agent_name, str(data_root), "test", str(scene_filter) if scene_filter else None,
                                      agent_kwargs=kwargs, score=score), folder, workers=workers, categories=cats,
                           progress=progress)
            pdms = float(res.results["pdms"].fillna(0.0).mean())
            if snapshot is not None:
                shutil.copy2(snapshot, folder / snapshot.name)
            entry = {"name": name, "seed": s, **fields, "split_hash": info["split_hash"],
                     "pdms_config": info["pdms_config"], "navsafe_version": info["navsafe_version"],
                     "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "stale": False, "stale_reason": None,
                     "pdms": pdms, "seconds": time.time() - t0}
            _write_json(folder / ENTRY_FILE, entry)  # a folder without entry.json is not on the board
            staged_all.append(SubmitResult(folder, name, s, False, pdms, len(fields["missing_tokens"]), 0))
        if all(r.skipped for r in staged_all):
            return staged_all
        marked = commit_board(board, info, cats)
        return [r if r.skipped else _swap_in(board, staging, r, marked) for r in staged_all]
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def submit_runs(board: Path, runs: list[tuple[str, int, Path]], data_root: Path, scene_filter: Path | None = None,
                categories: Path | None = None, workers: int = 1,
                progress: Callable[[int, int, str], None] | None = None) -> list[SubmitResult]:
    """Several finished ``navsafe eval`` runs ``(name, seed, run folder)`` onto the board in one
    process, each checked and re-scored as :func:`submit` with ``run=`` does it, and all or
    none: the board is written, and the seed folders swapped in, only when every run has passed.
    With at least as many runs as ``workers``, the runs are staged side by side, one per worker
    process (each run's tokens scored in that process: no pool per run for a few hundred tokens),
    else one after the other, each run's tokens over the workers."""

    keys = [(name, seed) for name, seed, _ in runs]
    dup = next((k for k in keys if keys.count(k) > 1), None)
    if dup is not None:
        raise BoardError(f"submit-runs: {dup[0]} seed {dup[1]} is given twice")
    if not runs:
        raise BoardError("submit-runs: no run given")
    for name, _, _ in runs:
        check_name(name)
    board, scene_filter, info, cats, staging = _prepare(board, data_root, scene_filter, categories)
    try:
        jobs = []
        for i, (name, seed, run) in enumerate(runs):
            own = staging / f"run-{i}"
            own.mkdir()
            jobs.append((i, (board, own, name, seed, Path(run), info, data_root, scene_filter, cats)))
        side_by_side = workers > 1 and len(runs) >= workers
        done: dict[int, SubmitResult] = {}
        if progress is not None:
            progress(0, len(runs), runs[0][0])
        if side_by_side:
            from navsafe.parallel import map_tokens

            for i, result in map_tokens(_stage_run_job, jobs, workers=workers):
                done[i] = result
                if progress is not None:
                    progress(len(done), len(runs), result.name)
        else:
            for i, args in jobs:
                done[i] = _stage_run(*args, workers=workers)
                if progress is not None:
                    progress(len(done), len(runs), args[2])
        staged = [(args[1], done[i]) for i, args in jobs]
        if all(r.skipped for _, r in staged):
            return [r for _, r in staged]
        marked = commit_board(board, info, cats)
        return [r if r.skipped else _swap_in(board, own, r, marked) for own, r in staged]
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _validate_copy(snapshot: Path, original: Path, data_root: Path, scene_filter: Path | None, allow_partial: bool):
    """:func:`~leaderboard.submission.load_and_validate` of the staged copy, its messages naming
    the file the submitter gave."""
    import dataclasses

    from leaderboard.submission import InvalidSubmission, SubmissionError, load_and_validate

    try:
        return load_and_validate(snapshot, data_root, "test", scene_filter, allow_partial)
    except InvalidSubmission as exc:
        raise InvalidSubmission(dataclasses.replace(exc.report, source=str(original))) from None
    except SubmissionError as exc:
        raise SubmissionError(str(exc).replace(str(snapshot), str(original))) from None


def _swap_in(board: Path, staging: Path, staged: SubmitResult, marked: int) -> SubmitResult:
    """Move a staged seed folder onto the board, replacing the old one (renames: the old folder is
    moved aside first and removed only once the new one is in)."""
    target = board / ENTRIES / staged.name / f"seed-{staged.seed}"
    target.parent.mkdir(parents=True, exist_ok=True)
    aside = staging / f"replaced-seed-{staged.seed}"
    if target.exists():
        target.rename(aside)
    staged.folder.rename(target)
    shutil.rmtree(aside, ignore_errors=True)
    return SubmitResult(target, staged.name, staged.seed, False, staged.pdms, staged.missing_tokens, marked)


#: a re-scored subscore or PDMS may differ from the run's by this much (float32 poses, summation order)
RESCORE_TOLERANCE = 1e-6


def _rescore_run(folder: Path, staging: Path, data_root: Path, scene_filter: Path | None, cats: dict[str, str],
                 workers: int) -> None:
    """Score the run's own trajectories again and refuse the run unless every token's subscores
    and PDMS come out as the run says (a hand-edited results.parquet, or trajectories that
    validation refuses, cannot reach the board)."""
    import pandas as pd

    from leaderboard.submission import write_trajectories_parquet
    from navsafe.evaluate.results import SUBSCORES, read_trajectories
    from navsafe.evaluate.run import EvalConfig, evaluate

    poses = read_trajectories(folder)
    results = pd.read_parquet(folder / "results.parquet").set_index("token")
    valid = results.index[results["valid"].astype(bool)]
    if not poses and len(valid):
        raise BoardError(f"--run {folder}: has no trajectories.parquet (navsafe eval writes it), so its scores "
                         "cannot be re-scored; run eval again or submit the agent")
    lacking = [t for t in valid if t not in poses]
    if lacking:
        raise BoardError(f"--run {folder}: token {lacking[0]} is scored but has no trajectory ({len(lacking)} such)")
    replay = write_trajectories_parquet(staging / "rescore.parquet", {t: poses[t] for t in valid}, check=False)
    epdms = "epdms" in results.columns  # a --score epdms run: its EPDMS is re-scored as well
    again = evaluate(EvalConfig("leaderboard.replay:ReplayAgent", str(data_root), "test",
                                str(scene_filter) if scene_filter else None, agent_kwargs={"file": str(replay)},
                                score="epdms" if epdms else "pdms"),
                     staging / "rescore", workers=workers, categories=cats).results.set_index("token")
    extra = tuple(c for c in again.columns if c.startswith("epdms")) if epdms else ()
    missing = [c for c in extra if c not in results.columns]
    if missing:
        raise BoardError(f"--run {folder}: has epdms but lacks column(s) {', '.join(missing)}")
    for col in ("valid", "pdms", *SUBSCORES, *extra):
        theirs, ours = results.loc[valid, col], again.loc[valid, col]
        if col == "valid":
            bad = valid[~ours.astype(bool).to_numpy()]
        else:
            both_nan = (theirs.isna() & ours.isna()).to_numpy()  # EC without a previous frame is NaN on both sides
            bad = valid[~(((theirs - ours).abs() <= RESCORE_TOLERANCE).to_numpy() | both_nan)]
        if len(bad):
            t = bad[0]
            got = again.loc[t, "error"] if col == "valid" else f"{again.loc[t, col]:.6g} (the run says {results.loc[t, col]:.6g})"
            raise BoardError(f"--run {folder}: token {t}: its trajectory re-scored gives {col} {got}; the run is refused "
                             f"({len(bad)} token(s) differ)")


def _check_run(run: Path, info: dict) -> None:
    """Refuse an eval run that did not score exactly the board's tokens with the board's scorer."""
    import pandas as pd

    manifest_path, results_path = run / "manifest.json", run / "results.parquet"
    if not manifest_path.is_file() or not results_path.is_file():
        raise BoardError(f"--run {run}: not a finished eval run (needs manifest.json and results.parquet)")
    from navsafe.evaluate.results import SUBSCORES
    from navsafe.user_files import parquet_rows, read_json

    manifest = read_json(manifest_path, "run manifest")
    parquet_rows(results_path, "run results")  # bounded before a row is decoded
    try:
        results = pd.read_parquet(results_path)
    except Exception as exc:  # noqa: BLE001 - a hand-made file: any reader error is the submitter's
        raise BoardError(f"--run {run}: results.parquet cannot be read ({type(exc).__name__})") from None
    missing = [c for c in ("token", "valid", "pdms", *SUBSCORES) if c not in results.columns]
    if missing:
        raise BoardError(f"--run {run}: results.parquet lacks column(s) {', '.join(missing)}")
    for col in ("pdms", *SUBSCORES):
        values = pd.to_numeric(results[col], errors="coerce")
        bad = results.loc[results["valid"].astype(bool) & ~values.between(0.0, 1.0), "token"]
        if len(bad):
            raise BoardError(f"--run {run}: {col} of token {bad.iloc[0]} is {values.loc[bad.index[0]]:g}, "
                             f"outside [0, 1] ({len(bad)} such tokens); a run's scores are refused, not clipped")
    tokens = sorted(results["token"])
    split_hash = _sha256_bytes("\n".join(tokens).encode())
    if split_hash != info["split_hash"]:
        raise BoardError(f"--run {run}: scored {len(tokens)} tokens, not the board's {info['n_tokens']} (another split "
                         "or filter); submit the agent instead")
    if manifest.get("config", {}).get("pdms_config") != info["pdms_config"]:
        raise BoardError(f"--run {run}: scored with another PDMS config than the board's; submit the agent instead")


def _stage_run_job(job: tuple[int, tuple]) -> tuple[int, SubmitResult]:
    """:func:`_stage_run` of one ``(index, arguments)`` in a worker process, its tokens scored there."""
    i, args = job
    return i, _stage_run(*args, workers=1)


def _stage_run(board: Path, staging: Path, name: str, seed: int, run: Path, info: dict, data_root: Path,
               scene_filter: Path | None, cats: dict[str, str], workers: int = 1) -> SubmitResult:
    """An existing eval run as an entry: its files copied into the staging folder first, then the
    copy checked (:func:`_check_run`: what is checked is what is kept), its trajectories re-scored
    (:func:`_rescore_run`: every number on the board is one the scorer produced), its configuration
    compared with the entry's other seeds; skipped when the board holds the same results for this
    name and seed."""
    import pandas as pd

    if not (run / "manifest.json").is_file() or not (run / "results.parquet").is_file():
        raise BoardError(f"--run {run}: not a finished eval run (needs manifest.json and results.parquet)")
    folder = staging / f"seed-{seed}"
    folder.mkdir(parents=True)
    for f in ("results.parquet", "manifest.json", "trajectories.parquet", "categories.md", "categories.csv"):
        if (run / f).is_file():
            shutil.copy2(run / f, folder / f)
    try:
        _check_run(folder, info)
        _rescore_run(folder, staging, data_root, scene_filter, cats, workers)
    except NavsafeError as exc:
        raise BoardError(str(exc).replace(str(folder), str(run))) from None
    manifest = read_json(folder / "manifest.json", "run manifest")
    _check_seed_configuration(board, name, {seed}, {"kind": "eval_run", "agent": manifest.get("agent"),
                                                    "agent_kwargs": manifest.get("config", {}).get("agent_kwargs")})
    sha = _sha256_bytes((folder / "results.parquet").read_bytes())
    entry_path = board / ENTRIES / name / f"seed-{seed}" / ENTRY_FILE
    if entry_path.is_file():
        old = json.loads(entry_path.read_text())
        if old.get("submission_sha256") == sha and not old.get("stale"):
            return SubmitResult(entry_path.parent, name, seed, True, old.get("pdms"), 0, 0)
    pdms = float(pd.read_parquet(folder / "results.parquet")["pdms"].fillna(0.0).mean())
    entry = {"name": name, "seed": seed, "kind": "eval_run", "source": str(run.resolve()),
             "agent": manifest.get("agent"), "agent_kwargs": manifest.get("config", {}).get("agent_kwargs"),
             "submission_sha256": sha, "missing_tokens": [], "split_hash": info["split_hash"],
             "pdms_config": info["pdms_config"], "navsafe_version": info["navsafe_version"],
             "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "stale": False, "stale_reason": None, "pdms": pdms}
    _json_ready(entry, f"--run {run}")
    _write_json(folder / ENTRY_FILE, entry)
    return SubmitResult(folder, name, seed, False, pdms, 0, 0)


