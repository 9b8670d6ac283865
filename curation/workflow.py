"""The steps around the label queue: queue from a ranking, the next cycle, batch import, the
export of a split, and a simulated curator for the embedded world (seed paper Sec. 4, Fig. 3)."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from curation.categories import NONE_CODE
from curation.queue import CHECKING, CLAIMED, DISPUTED, LABELLED, PENDING, VERIFIED, LabelQueue, QueueError, agreement
from navsafe.safe_text import md_cell

#: Columns of the ranking a queued item carries in its ``info``.
INFO_COLUMNS = ("pdms", "no_at_fault_collisions", "drivable_area_compliance", "ego_progress",
                "time_to_collision_within_bound", "comfort", "driving_direction_compliance", "clip_pdms",
                "difficulty", "score", "clip_rank", "planners", "planner_poses", "planner_poses_from")

SIMULATED = "simulated"


def read_ranking(path: str | Path) -> tuple[pd.DataFrame, dict[str, Any]]:
    """A ``ranking.parquet`` of ``navsafe curate rank`` and its manifest (beside it)."""
    path = Path(path)
    if path.is_dir():
        path = path / "ranking.parquet"
    if not path.is_file():
        raise QueueError(f"{path}: no ranking (make one with `navsafe curate rank ... --out DIR`)")
    frames = pd.read_parquet(path)
    missing = {"token", "log_name", "rank", "split", "clip_rank"} - set(frames.columns)
    if missing:
        raise QueueError(f"{path}: missing column(s) {', '.join(sorted(missing))}; not a navsafe ranking")
    manifest_path = path.parent / "manifest.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.is_file() else {}
    return frames.sort_values("rank", kind="stable").reset_index(drop=True), manifest


def _rows(frames: pd.DataFrame) -> list[dict[str, Any]]:
    """Queue rows of ranking frames: token, log name, rank and the info columns as plain JSON
    values (absent where missing or not finite)."""
    rows = []
    for rec in frames.to_dict("records"):
        row = {"token": rec["token"], "log_name": rec["log_name"], "rank": int(rec["rank"])}
        for c in INFO_COLUMNS:
            v = _plain(rec.get(c))
            if v is None or (isinstance(v, float) and not np.isfinite(v)):
                continue
            row[c] = v
        rows.append(row)
    return rows


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()]
    if isinstance(value, list):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def queue_from_ranking(db: Path, ranking: Path, top: int, target: int | None = None) -> tuple[LabelQueue, int]:
    """Create (or extend) the queue at ``db`` with the ``top`` weakest frames of ``ranking`` that it
    does not hold yet. Refused whole when the ranking's split is not the queue's."""
    frames, manifest = read_ranking(ranking)
    split = str(frames["split"].iloc[0]) if len(frames) else str(manifest.get("split", "?"))
    label = str(manifest.get("data_label", "?"))
    queue = LabelQueue.open(db) if Path(db).exists() else LabelQueue.create(db, split, label, target)
    if queue.split != split:
        theirs = queue.split
        queue.close()
        raise QueueError(f"{db} queues frames of split '{theirs}'; {ranking} ranks split '{split}'")
    held = {it.token for it in queue.items()}
    fresh = frames[~frames["token"].isin(held)].head(top)
    rows = _rows(fresh)
    return queue, queue.enqueue(rows, split)


def cycle(db: Path, ranking: Path, top: int) -> tuple[int, int]:
    """The next round (paper Fig. 3, step 3): drop the clips that hold a labelled frame, take the
    ``top`` weakest frames of the other clips (in the ranking's order) and queue them. Returns
    ``(clips left out, frames queued)``. Rank anew first (``navsafe curate rank``) to re-sort with
    new runs."""
    frames, _ = read_ranking(ranking)
    with LabelQueue.open(db) as queue:
        if queue.split != str(frames["split"].iloc[0]):
            raise QueueError(f"{db} queues frames of split '{queue.split}'; {ranking} ranks split "
                             f"'{frames['split'].iloc[0]}'")
        items = queue.items()
        labelled_logs = {it.log_name for it in items if it.label is not None}
        held = {it.token for it in items}
        rest = frames[~frames["log_name"].isin(labelled_logs) & ~frames["token"].isin(held)]
        rows = _rows(rest.head(top))
        return len(labelled_logs), queue.enqueue(rows, queue.split)


def import_labels(db: Path, csv: Path, curator: str) -> int:
    """Labels from a CSV (``token, category``: a code or a full name; optional ``curator`` column
    overriding ``curator``). Every row is checked before any is written; returns the count."""
    from navsafe.user_files import read_csv

    if not csv.is_file():
        raise QueueError(f"{csv}: no such file")
    frame = read_csv(csv, "label CSV", ("token", "category"))
    with LabelQueue.open(db) as queue:
        by_name = {c.name.lower(): c.code for c in queue.categories()}
        codes = {c.code for c in queue.categories()}
        plan = []
        seen: dict[str, int] = {}
        for i, rec in enumerate(frame.to_dict("records"), start=2):
            token, cat = str(rec["token"]).strip(), str(rec["category"]).strip()
            if token in seen:
                raise QueueError(f"{csv} line {i}: token {token} repeats line {seen[token]}; nothing was imported")
            seen[token] = i
            code = cat if cat in codes else by_name.get(cat.lower())
            if code is None:
                raise QueueError(f"{csv} line {i}: token {token}: unknown category {cat!r} (known: {', '.join(sorted(codes))})")
            who = str(rec.get("curator") or curator).strip() if isinstance(rec.get("curator"), str) else curator
            if not who or len(who) > 80 or any(not ch.isprintable() for ch in who):
                raise QueueError(f"{csv} line {i}: token {token}: curator {who!r}: give a printable name of at most 80 "
                                 "characters; nothing was imported")
            it = queue.item(token)
            if it.state not in (PENDING, CLAIMED) or (it.state == CLAIMED and it.curator != who):
                raise QueueError(f"{csv} line {i}: token {token} is {it.state}"
                                 f"{' by ' + it.curator if it.curator else ''}; nothing was imported")
            plan.append((token, who, code))
        for token, who, code in plan:
            queue.submit(token, who, code)
    return len(plan)


# ------------------------------------------------------------------------- export
@dataclass(frozen=True)
class ExportResult:
    scene_filter: Path
    categories: Path
    datasheet: Path
    n_tokens: int


def export_split(db: Path, out: Path, verified_only: bool = False) -> ExportResult:
    """The curated split: a NAVSIM scene filter of its safety-critical tokens
    (``navsafe_split.yaml``), ``categories.csv`` (token, category, code, curators, verified, state:
    what ``navsafe eval --categories`` reads) and ``datasheet.md``. Disputed items are left out
    (listed in the datasheet); ``verified_only`` keeps only confirmed ones."""
    from navsafe.data.scene_filter import SceneFilter, write_scene_filter

    with LabelQueue.open(db, read_only=True) as queue:
        cats = {c.code: c for c in queue.categories()}
        items = queue.items()
        status = queue.status()
        agree = agreement(queue)
        split, label = queue.split, queue.meta("data_label")
        audit = queue.audit()
    keep_states = (VERIFIED,) if verified_only else (LABELLED, CHECKING, VERIFIED)
    rows = []
    for it in items:
        if it.label is None or it.state not in keep_states or it.label == NONE_CODE:
            continue
        curators = [c for c in (it.labeller, it.verifier if it.verdict else None) if c]
        rows.append({"token": it.token, "log_name": it.log_name, "category": cats[it.label].name, "code": it.label,
                     "curators": ";".join(curators), "verified": it.state == VERIFIED, "state": it.state})
    table = pd.DataFrame(rows, columns=["token", "log_name", "category", "code", "curators", "verified", "state"])
    out.mkdir(parents=True, exist_ok=True)
    # the three files are written under temporary names first and renamed together at the end: a
    # kill leaves the old export or the new one, never a mix of half-written files
    stage = {name: out / f".{name}.{os.getpid()}.tmp" for name in ("navsafe_split.yaml", "categories.csv", "datasheet.md")}
    write_scene_filter(stage["navsafe_split.yaml"], SceneFilter(
        num_history_frames=4, num_future_frames=10, frame_interval=1, has_route=True,
        log_names=tuple(sorted(set(table["log_name"]))) or None, tokens=tuple(table["token"])))
    sf_path, cat_path = out / "navsafe_split.yaml", out / "categories.csv"
    from navsafe.safe_text import csv_cell

    table.drop(columns=["log_name"]).assign(category=lambda d: d["category"].map(csv_cell),
                                            curators=lambda d: d["curators"].map(csv_cell)).to_csv(
        stage["categories.csv"], index=False)
    disputed = [it for it in items if it.state == DISPUTED]
    simulated = any(a["detail"] == SIMULATED for a in audit if a["action"] == "label")
    lines = ["# navsafe split: datasheet", ""]
    if label.startswith("SYNTHETIC"):
        lines += [f"_{label}_", ""]
    if simulated:
        lines += ["_Labels from the simulated curator (`navsafe curate simulate`), not from people._", ""]
    lines += [f"- Queue: `{db}` (split `{split}`), exported {time.strftime('%Y-%m-%d %H:%M')}"
              f"{' (verified labels only)' if verified_only else ''}.",
              f"- Items: {status['items']} queued, {status['labelled']} labelled; {len(table)} safety-critical "
              f"frames in this split ({int(table['verified'].sum()) if len(table) else 0} verified), "
              f"{status['categories'].get(NONE_CODE, 0)} labelled none, {len(disputed)} disputed (left out).",
              f"- Curators: {', '.join(md_cell(c) for c in sorted(status['curators'])) or 'none'}.",
              f"- Agreement (Cohen's kappa, first vs second label, {agree['pairs']} pairs): "
              f"{_fmt(agree['kappa'])}.", "",
              "| code | category | frames | verified | kappa (that category vs the rest) | NHTSA scenarios |",
              "|---|---|---|---|---|---|"]
    per = agree.get("per_category", {})
    for code, cat in cats.items():
        n = int((table["code"] == code).sum())
        v = int(table.loc[table["code"] == code, "verified"].sum())
        if n == 0 and cat.source == "builtin" and code == NONE_CODE:
            continue
        k = per.get(code, {}).get("kappa", float("nan"))
        lines.append(f"| {md_cell(code)} | {md_cell(cat.name)} | {n} | {v} | {_fmt(k)} | {', '.join(map(str, cat.nhtsa)) or '-'} |")
    stage["datasheet.md"].write_text("\n".join(lines) + "\n")
    for name, tmp in stage.items():
        os.replace(tmp, out / name)
    return ExportResult(sf_path, cat_path, out / "datasheet.md", len(table))


def _fmt(x: float) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.3f}"


# ------------------------------------------------------------------------- simulated curator
def world_truth(data_root: str | Path) -> dict[str, str]:
    """``token -> category code`` (``none``, the queue's answer, for ordinary frames) from an embedded
    world's ``token_categories.csv``."""
    from navsafe.categories import navsafe_categories
    from navsafe.data.root import DataRoot

    world = DataRoot(data_root)
    names = world.token_categories()
    if names is None:
        raise QueueError(f"{data_root}: not an embedded world (no {world.token_categories_path.relative_to(world.path)}): "
                         "the simulated curator labels from that ground truth")
    table = navsafe_categories()
    return {t: (cat.code if (cat := table.find(n)) is not None else NONE_CODE) for t, n in names.items()}


@dataclass(frozen=True)
class SimulationReport:
    labelled: int
    verified: int
    disputed: int
    precision: float  # of the exported safety-critical labels, the share whose category is right
    recall: float  # of the queued frames that are safety-critical, the share exported with the right category
    label_accuracy: float  # first labels equal to the truth


def simulate(db: Path, data_root: str | Path, curators: int = 2, error_rate: float = 0.05, seed: int = 0,
             verify: bool = True, batch: int = 10, progress: Callable[[int, int, str], None] | None = None
             ) -> SimulationReport:
    """Label every pending item from the world's ground truth with ``curators`` simulated curators
    (``simulated-1`` ...) taking turns; each label is wrong with probability ``error_rate`` (a
    uniformly drawn other category); with ``verify`` every label is checked by another simulated
    curator (same error rate). Labels are marked ``simulated`` in the audit table."""
    if curators < 1 or (verify and curators < 2):
        raise QueueError(f"--curators {curators}: needs >= 1, and >= 2 to verify")
    if not 0.0 <= error_rate <= 1.0:
        raise QueueError(f"--error-rate {error_rate}: must lie in [0, 1]")
    truth = world_truth(data_root)
    rng = np.random.default_rng(seed)
    names = [f"simulated-{i + 1}" for i in range(curators)]
    with LabelQueue.open(db) as queue:
        codes = [c.code for c in queue.categories()]
        missing = [it.token for it in queue.items() if it.token not in truth]
        if missing:
            raise QueueError(f"token {missing[0]}: not in the world's manifest ({data_root}); is this the queue's data?")

        def answer(token: str) -> str:
            right = truth[token]
            if rng.random() < error_rate and len(codes) > 1:
                return str(rng.choice([c for c in codes if c != right]))
            return right

        total = queue.status()["states"][PENDING]
        done = 0
        turn = 0
        while True:
            who = names[turn % curators]
            turn += 1
            items = queue.claim(who, batch)
            if not items:
                break
            for it in items:
                queue.submit(it.token, who, answer(it.token), note=SIMULATED)
                done += 1
                if progress:
                    progress(done, total, it.token)
        while verify:  # rounds over the curators until a whole round finds nothing to check
            checked = 0
            for who in names:
                for it in queue.claim_verification(who, batch):
                    queue.verify(it.token, who, answer(it.token), note=SIMULATED)
                    checked += 1
            if checked == 0:
                break
        items = queue.items()
    first = [it for it in items if it.label is not None]
    exported = [it for it in first if it.state != DISPUTED and it.label != NONE_CODE]
    critical = [it for it in items if truth[it.token] != NONE_CODE]
    right = sum(truth[it.token] == it.label for it in exported)
    return SimulationReport(
        labelled=len(first), verified=sum(it.state == VERIFIED for it in items),
        disputed=sum(it.state == DISPUTED for it in items),
        precision=right / len(exported) if exported else float("nan"),
        recall=sum(1 for it in critical if it.state != DISPUTED and it.label == truth[it.token]) / len(critical)
        if critical else float("nan"),
        label_accuracy=sum(truth[it.token] == it.label for it in first) / len(first) if first else float("nan"))


def repopulate(db: Path, embeddings: Path, category: str, n: int) -> list[tuple[str, float]]:
    """Paper step 2: the ``n`` frames nearest in CLIP space to the frames labelled ``category``
    go to the front of the queue (queued first if they were not)."""
    from curation.clip_cluster import propose_similar
    from curation.clip_embed import read_embeddings

    emb, _, _ = read_embeddings(embeddings)
    with LabelQueue.open(db) as queue:
        queue.category(category)
        labelled = queue.labelled()
        items = {it.token: it for it in queue.items()}
        exclude = {t for t, it in items.items() if it.state != PENDING}
        picks = propose_similar(emb, labelled, category, n, exclude)
        new = [t for t, _ in picks if t not in items]
        if new:
            logs = dict(zip(emb["token"], emb["log_name"]))
            top_rank = max((it.rank for it in items.values()), default=0) + 1
            queue.enqueue([{"token": t, "log_name": logs[t], "rank": top_rank + i, "repopulated_for": category}
                           for i, t in enumerate(new)], queue.split)
        priority = 1.0 + max((it.priority for it in items.values()), default=0.0)
        queue.prioritise([t for t, _ in picks], priority)
    return picks
