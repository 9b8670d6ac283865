"""A failure gallery: per category, the worst tokens of each entry, drawn small.

For every navsafe category of the board and every ranked entry (stale ones are left out), the
``k`` tokens with the lowest PDMS of the entry's *first seed* (the seed whose trajectory is drawn;
ties by token) among those scoring below 1. Each gets a thumbnail: the BEV of the current frame
beside CAM_F0 (:func:`navsafe.render.bev.render_scene`), the entry's trajectory from that seed's
``trajectories.parquet`` in red (when the run kept it) and the logged human trajectory in green,
plus the subscores that failed (``< 1``, e.g. ``DAC 0, EP 0.43``).

Thumbnails are JPEG, :data:`THUMB_WIDTH_PX` wide, cached as ``out/gallery/<entry>/seed-<n>/<token>-<hash>.jpg``
(the hash covers what is drawn: trajectory, scores, data root; an existing one is reused). A thumbnail that cannot be drawn (missing sensor file, map, log or
token; an unreadable data root) becomes a one-line note in its place; the gallery still builds.
"""

from __future__ import annotations

import hashlib
import os
import re
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from leaderboard.board import Board, EntryRun
from leaderboard.stats import SHORT, board_categories

THUMB_WIDTH_PX = 600
HUMAN_COLOUR = "#2e7d32"  # green
ENTRY_COLOUR = "#c62828"  # red
GALLERY_DIR = "gallery"
#: Subscores shown when they fail, in the order of the tables.
FAILED_ORDER: tuple[str, ...] = ("no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
                                 "time_to_collision_within_bound", "ego_progress", "comfort")


@dataclass(frozen=True)
class GalleryItem:
    """One token of one entry: its scores, and a thumbnail (``image``) or why there is none (``note``)."""

    category: str
    entry: str
    seed: int
    token: str
    pdms: float
    failed: str  # "DAC 0, EP 0.43", or "invalid: <reason>"
    image: Path | None = None
    note: str | None = None


@dataclass
class Gallery:
    k: int
    items: list[GalleryItem] = field(default_factory=list)
    note: str | None = None  # why the whole gallery is empty or partial (e.g. no categories)

    def by_category(self) -> dict[str, dict[str, list[GalleryItem]]]:
        out: dict[str, dict[str, list[GalleryItem]]] = {}
        for item in self.items:
            out.setdefault(item.category, {}).setdefault(item.entry, []).append(item)
        return out


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name) or "_"


def _fmt(value: float) -> str:
    return f"{value:.2f}".rstrip("0").rstrip(".") if value else "0"


def failed_subscores(row: pd.Series) -> str:
    """``"DAC 0, EP 0.43"``: the subscores below 1 of one results row (``"invalid: ..."`` for an
    invalid row, ``"-"`` when none failed)."""
    if not bool(row.get("valid", True)):
        reason = row.get("error")
        return "invalid" + (f": {str(reason).splitlines()[0][:120]}" if isinstance(reason, str) and reason else "")
    parts = [f"{SHORT[m]} {_fmt(float(row[m]))}" for m in FAILED_ORDER
             if m in row.index and pd.notna(row[m]) and float(row[m]) < 1.0 - 1e-9]
    return ", ".join(parts) or "-"


def worst_tokens(run: EntryRun, tokens: set[str], k: int) -> pd.DataFrame:
    """The ``k`` rows of ``run.results`` among ``tokens`` with the lowest PDMS below 1 (invalid = 0)."""
    df = run.results[run.results["token"].astype(str).isin(tokens)].copy()
    df["token"] = df["token"].astype(str)
    df["_pdms"] = df["pdms"].where(df["valid"].astype(bool), 0.0).fillna(0.0)
    df = df[df["_pdms"] < 1.0 - 1e-9]
    return df.sort_values(["_pdms", "token"], kind="stable").head(k)


def _scene_filter(board: Board, log_names: list[str]):
    """The board's scene filter (when its file is there) or the loader's default, limited to the
    logs the gallery needs (so a large split is not indexed for a few thumbnails)."""
    from navsafe.data.scene_filter import SceneFilter, read_scene_filter

    sf_info = board.info.get("scene_filter")
    path = sf_info.get("path") if isinstance(sf_info, dict) else sf_info
    base = SceneFilter(frame_interval=1)
    if isinstance(path, str) and path and Path(path).is_file():
        base = read_scene_filter(path)
    return replace(base, log_names=tuple(sorted(set(log_names))), tokens=None, max_scenes=None)


def _key(board: Board, poses: np.ndarray | None, title: str, failed: str) -> str:
    """A short hash of what a thumbnail shows, so a re-scored entry is drawn again, not reused."""
    h = hashlib.sha256(f"{board.data_root}|{board.synthetic_label}|{title}|{failed}|{THUMB_WIDTH_PX}|no-legend|fixed-layout".encode())
    if poses is not None:
        h.update(np.ascontiguousarray(poses, dtype=np.float64).tobytes())
    return h.hexdigest()[:10]


def _one_line(exc: BaseException) -> str:
    text = "; ".join(part.strip() for part in str(exc).splitlines() if part.strip())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _thumbnail(loader, token: str, entry: str, poses: np.ndarray | None, out: Path, synthetic_note: str | None,
               title: str) -> Path:
    """Draw one thumbnail (BEV + CAM_F0, trajectories) to ``out`` as JPEG, atomically."""
    from PIL import Image

    from navsafe.data.scene import SensorConfig
    from navsafe.render.bev import scene_pixels

    current = loader.scene_filter.num_history_frames - 1  # only the current frame's camera is drawn
    scene = loader.load(token, sensor_config=SensorConfig(cam_f0=(current,)))
    trajectories: dict[str, tuple[np.ndarray, str]] = {}
    try:
        trajectories["human"] = (loader.human_trajectory(token).poses, HUMAN_COLOUR)
    except ValueError:  # too near the end of its log for 8 poses: the BEV still shows the logged future
        pass
    if poses is not None and entry != "human":
        trajectories[entry] = (poses, ENTRY_COLOUR)
    out.parent.mkdir(parents=True, exist_ok=True)
    pixels = scene_pixels(scene, synthetic_note=synthetic_note, trajectories=trajectories, title=title, dpi=60,
                          legend=False)  # the gallery's caption says what red and green are
    img = Image.fromarray(pixels)
    if img.width > THUMB_WIDTH_PX:
        img = img.resize((THUMB_WIDTH_PX, round(img.height * THUMB_WIDTH_PX / img.width)), Image.LANCZOS)
    part = out.with_name(out.name + ".part")
    try:
        img.save(part, format="JPEG", quality=80)
        os.replace(part, out)
    finally:
        if part.exists():
            part.unlink()
    return out


def failure_gallery(board: Board, out: str | Path, k: int = 3,
                    progress: Callable[[int, int, str], None] | None = None, workers: int = 1) -> Gallery:
    """Draw (or reuse) the failure gallery of ``board`` under ``out/gallery/``; see the module doc.
    ``progress(done, total, token)`` after each thumbnail; ``workers`` processes draw the missing
    thumbnails (1: in this process)."""
    from navsafe.evaluate.results import read_trajectories

    gallery = Gallery(k=k)
    cats = board_categories(board.categories)
    if k < 1 or not board.entries:
        gallery.note = "no gallery (k < 1 or no entries)"
        return gallery
    if not cats:
        gallery.note = "no navsafe categories on this board: no failure gallery"
        return gallery
    tokens_of = {c: {t for t, cat in board.categories.items() if cat == c} for c in cats}
    picks: list[tuple[str, EntryRun, pd.Series]] = []
    for category in cats:
        for runs in board.entries.values():
            for _, row in worst_tokens(runs[0], tokens_of[category], k).iterrows():
                picks.append((category, runs[0], row))
    if not picks:
        gallery.note = "no entry scores below 1 on any category token"
        return gallery
    root = Path(out) / GALLERY_DIR
    need = [str(row["log_name"]) for _, _, row in picks if isinstance(row.get("log_name"), str)]
    trajectories: dict[Path, dict[str, np.ndarray]] = {}
    items: list[GalleryItem] = []
    jobs: list[tuple[int, str, str, np.ndarray | None, Path, str | None, str]] = []
    for i, (category, run, row) in enumerate(picks):
        token = str(row["token"])
        pdms = float(row["_pdms"])
        if run.folder not in trajectories:
            try:
                trajectories[run.folder] = read_trajectories(run.folder)
            except Exception:  # noqa: BLE001 - an unreadable file: draw without the trajectory
                trajectories[run.folder] = {}
        poses = trajectories[run.folder].get(token)
        failed = failed_subscores(row)
        title = f"{run.name} · {token} · PDMS {pdms:.2f}"
        image_path = root / _safe(run.name) / f"seed-{run.seed}" / f"{_safe(token)}-{_key(board, poses, title, failed)}.jpg"
        items.append(GalleryItem(category, run.name, run.seed, token, pdms, failed,
                                 image_path if image_path.is_file() else None))
        if not image_path.is_file():
            jobs.append((i, token, run.name, poses, image_path, board.synthetic_label, title))
    done = len(items) - len(jobs)
    if progress is not None and done:
        progress(done, len(items), "cached")
    if jobs:
        from navsafe.parallel import map_tokens

        split = str(board.info.get("split", "test"))
        loader_args = (board.data_root, split, _scene_filter(board, need))
        try:  # checked here once, so an unreadable data root is one note per thumbnail, not a broken pool
            _init_loader(*loader_args)
            loader_error = None
        except Exception as exc:  # noqa: BLE001 - reported as every thumbnail's note
            loader_error = _one_line(exc)
        if loader_error is not None:
            results = iter([(job[0], None, f"not drawn: {loader_error}") for job in jobs])
        else:
            results = map_tokens(_draw_job, jobs, backend="process", workers=min(max(1, workers), len(jobs)),
                                 initializer=_init_loader, initargs=loader_args,
                                 on_crash=lambda job, reason: (job[0], None, f"not drawn: {reason}"))
        for i, image, note in results:
            items[i] = replace(items[i], image=image, note=note)
            done += 1
            if progress is not None:
                progress(done, len(items), items[i].token)
    gallery.items.extend(items)
    return gallery


_WORKER_LOADER: Any = None
_WORKER_LOADER_ARGS: tuple[Any, ...] | None = None


def _init_loader(data_root: Any, split: str, scene_filter: Any) -> None:
    """Per gallery worker: the scene loader of the board's data (limited to the logs needed); kept
    when it is already built for the same arguments (the in-process case after the parent's check)."""
    global _WORKER_LOADER, _WORKER_LOADER_ARGS
    from navsafe.data.loader import SceneLoader

    args = (data_root, split, scene_filter)
    if _WORKER_LOADER is not None and _WORKER_LOADER_ARGS == args:
        return
    _WORKER_LOADER = SceneLoader(data_root, split, scene_filter)
    _WORKER_LOADER_ARGS = args


def _draw_job(job: tuple[int, str, str, np.ndarray | None, Path, str | None, str]) -> tuple[int, Path | None, str | None]:
    """One thumbnail in a gallery worker: ``(index, image, None)`` or ``(index, None, note)``."""
    i, token, entry, poses, image_path, synthetic_label, title = job
    try:
        return i, _thumbnail(_WORKER_LOADER, token, entry, poses, image_path, synthetic_label, title), None
    except Exception as exc:  # noqa: BLE001 - any failure to draw is a note, not a crash
        return i, None, f"not drawn: {_one_line(exc)}"
