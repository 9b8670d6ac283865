"""Pictures of queued frames for the curator: BEV + front camera, human and planner trajectories.

:func:`item_picture` draws one item (the current frame of its token) as a PNG; :class:`Prefetcher`
draws the next items in one background thread, so the labelling screen seldom waits, and turns a
failure to draw (a missing sensor file, an unreadable map, a token the data root lacks) into a
one-line reason instead of an exception.
"""

from __future__ import annotations

import os
import re
import tempfile
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeoutError  # not the builtin before Python 3.11
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from curation.queue import Item

HUMAN_COLOUR = "#2e7d32"  # green
PLANNER_COLOUR = "#c62828"  # red


def picture_path(out_dir: Path, token: str) -> Path:
    """Where the picture of ``token`` lives (``out_dir/<token>.png``; odd characters become ``_``)."""
    return Path(out_dir) / (re.sub(r"[^A-Za-z0-9_.-]", "_", token) + ".png")


def _planner_poses(info: dict[str, Any]) -> np.ndarray | None:
    """``info['planner_poses']`` as ``(K, 3)`` float64 ego-frame poses, or None if absent or malformed."""
    raw = info.get("planner_poses")
    if raw is None:
        return None
    try:
        poses = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if poses.ndim != 2 or poses.shape[0] < 1 or poses.shape[1] != 3 or not np.isfinite(poses).all():
        return None
    return poses


def _score(info: dict[str, Any], key: str) -> str:
    value = info.get(key)
    return f"{float(value):.2f}" if isinstance(value, (int, float)) else "?"


def picture_title(item: Item, planner_recorded: bool) -> str:
    """``token · clip · PDMS`` (and a second line when the planner's trajectory is missing)."""
    title = (f"{item.token}  ·  clip {item.log_name}  ·  planner PDMS {_score(item.info, 'pdms')}"
             f"  ·  clip PDMS {_score(item.info, 'clip_pdms')}")
    return title if planner_recorded else title + "\nplanner trajectory not recorded"


def item_picture(loader, item: Item, out_dir: str | Path, synthetic_note: str | None) -> Path:
    """The picture of ``item``: BEV of its current frame beside CAM_F0, the human trajectory (green)
    and the planner's (red, where the queue recorded ``planner_poses``), written to
    ``out_dir/<token>.png`` (atomically: a temporary file, then ``os.replace``). An existing picture
    is reused. ``loader``: a :class:`~navsafe.data.loader.SceneLoader` over the queue's split;
    ``synthetic_note``: the data root's synthetic label (drawn on the picture), None for real data."""
    from navsafe.data.scene import SensorConfig
    from navsafe.render.bev import render_scene

    out = picture_path(Path(out_dir), item.token)
    if out.is_file():
        return out
    current = loader.scene_filter.num_history_frames - 1  # only the current frame's camera is drawn
    scene = loader.load(item.token, sensor_config=SensorConfig(cam_f0=(current,)))
    trajectories: dict[str, tuple[np.ndarray, str]] = {}
    try:
        trajectories["human (4 s)"] = (loader.human_trajectory(item.token).poses, HUMAN_COLOUR)
    except ValueError:  # a frame near the end of its log: the BEV still shows the logged future it has
        pass
    planner = _planner_poses(item.info)
    if planner is not None:
        names = item.info.get("planners")
        name = "planner" + (f" ({', '.join(map(str, names))})" if isinstance(names, list) and names else "")
        trajectories[name] = (planner, PLANNER_COLOUR)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.stem}.", suffix=".png", dir=out.parent)
    os.close(fd)
    try:
        render_scene(scene, tmp, synthetic_note=synthetic_note, trajectories=trajectories,
                     title=picture_title(item, planner is not None))
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


@dataclass(frozen=True)
class Picture:
    """A drawn picture (``path``) or why there is none (``error``, one line)."""

    path: Path | None = None
    error: str | None = None


def _one_line(exc: BaseException) -> str:
    text = "; ".join(part.strip() for part in str(exc).splitlines() if part.strip())
    return text or type(exc).__name__


class Prefetcher:
    """Draws item pictures in one background thread (``concurrent.futures``), one future per token.

    ``make_loader()`` builds the scene loader; it runs in the worker, on the first picture, so the
    session starts at once, and a failure to build it is every picture's reason. :meth:`get` never
    raises for a failure to draw: it returns a :class:`Picture` with the one-line reason.
    """

    def __init__(self, make_loader: Callable[[], Any], out_dir: str | Path, synthetic_note: str | None) -> None:
        self._make_loader = make_loader
        self._loader: Any = None
        self._loader_error: BaseException | None = None
        self._out_dir = Path(out_dir)
        self._synthetic_note = synthetic_note
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="navsafe-picture")
        self._futures: dict[str, Future[Picture]] = {}
        self._lock = threading.Lock()

    def _loader_once(self) -> Any:
        if self._loader is None and self._loader_error is None:
            try:
                self._loader = self._make_loader()
            except Exception as exc:  # noqa: BLE001 - any failure is reported, the session goes on
                self._loader_error = exc
        if self._loader_error is not None:
            raise self._loader_error
        return self._loader

    def _draw(self, item: Item) -> Picture:
        try:
            return Picture(path=item_picture(self._loader_once(), item, self._out_dir, self._synthetic_note))
        except Exception as exc:  # noqa: BLE001 - a picture that cannot be drawn must not end the session
            return Picture(error=_one_line(exc))

    def submit(self, item: Item) -> None:
        """Start drawing ``item``'s picture (once per token; a no-op if it is started already)."""
        with self._lock:
            if item.token not in self._futures:
                self._futures[item.token] = self._pool.submit(self._draw, item)

    def get(self, item: Item, timeout_s: float | None = None) -> Picture:
        """``item``'s picture, waiting for it up to ``timeout_s`` (None: as long as it takes)."""
        self.submit(item)
        future = self._futures[item.token]
        try:
            return future.result(timeout=timeout_s)
        except FutureTimeoutError:
            return Picture(error=f"still drawing after {timeout_s:.0f} s")

    def close(self) -> None:
        """Stop: pictures not yet started are dropped; the one being drawn is finished."""
        self._pool.shutdown(wait=True, cancel_futures=True)
