"""The non-reactive observation the proposals are scored against (NAVSIM's ``PDMObservation``).

NAVSIM's metric cache holds 51 occupancy maps (t = 0.0 .. 5.0 s at 0.1 s) of box polygons keyed by
track token, and ``unique_objects`` (token -> first-seen tracked object). Here that is one set of
per-track arrays over the 51 steps: presence, box corners, centroids, plus what NAVSIM takes from the
*first sighting*: type, heading and velocity (used for "stopped track" and the ahead/behind tests),
while polygon and centroid are those at the current step.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely

from navsafe.errors import NavsafeError
from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.footprint import box_corners

#: nuplan tracked-object type names (lower case) as written in OpenScene ``gt_names``.
TRACK_TYPES = ("vehicle", "pedestrian", "bicycle", "traffic_cone", "barrier", "czone_sign", "generic_object", "ego")


@dataclass(frozen=True, eq=False)
class Observation:
    """Tracks over the observation window.

    Attributes:
        track_ids: ``(M,)`` track tokens.
        track_types: ``(M,)`` type names of the first sighting (see :data:`TRACK_TYPES`).
        present: ``(S, M) bool``, whether track m is in occupancy map s (S = 51 in NAVSIM).
        corners: ``(S, M, 4, 2) float64`` box corners, global frame (NaN where absent).
        first_heading_rad: ``(M,)`` heading at the first sighting.
        first_velocity_mps: ``(M, 2)`` global velocity at the first sighting (0 for static objects).
    """

    track_ids: tuple[str, ...]
    track_types: tuple[str, ...]
    present: np.ndarray
    corners: np.ndarray
    first_heading_rad: np.ndarray
    first_velocity_mps: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "track_ids", tuple(str(t) for t in self.track_ids))
        object.__setattr__(self, "track_types", tuple(str(t).lower() for t in self.track_types))
        m = len(self.track_ids)
        if len(set(self.track_ids)) != m:
            raise NavsafeError("track_ids: track tokens must be unique")
        if len(self.track_types) != m:
            raise NavsafeError(f"track_types: expected {m} entries, got {len(self.track_types)}")
        unknown = sorted(set(self.track_types) - set(TRACK_TYPES))
        if unknown:
            raise NavsafeError(f"track_types: unknown type(s) {unknown}; expected one of {TRACK_TYPES}")
        present = np.asarray(self.present, dtype=bool)
        if present.ndim != 2 or present.shape[1] != m:
            raise NavsafeError(f"present: expected shape (S, {m}), got {present.shape}")
        corners = np.asarray(self.corners, dtype=np.float64)
        if corners.shape != present.shape + (4, 2):
            raise NavsafeError(f"corners: expected shape {present.shape + (4, 2)}, got {corners.shape}")
        corners = np.where(present[..., None, None], corners, np.nan)
        if not np.isfinite(corners[present]).all():
            raise NavsafeError("corners: non-finite coordinates for a present track")
        heading = np.asarray(self.first_heading_rad, dtype=np.float64).reshape(m)
        velocity = np.asarray(self.first_velocity_mps, dtype=np.float64).reshape(m, 2)
        for name, arr in (("present", present), ("corners", corners), ("first_heading_rad", heading),
                          ("first_velocity_mps", velocity)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_boxes(
        cls,
        track_ids: Sequence[str],
        track_types: Sequence[str],
        centers_xy: np.ndarray,
        headings_rad: np.ndarray,
        lengths_m: np.ndarray,
        widths_m: np.ndarray,
        velocities_mps: np.ndarray | None = None,
        present: np.ndarray | None = None,
        config: PDMSConfig = DEFAULT_CONFIG,
    ) -> Observation:
        """Boxes per step: ``centers_xy (S, M, 2)``, ``headings_rad (S, M)``, sizes ``(M,)`` (first sighting),
        ``velocities_mps (S, M, 2)`` global (optional, zero if missing), ``present (S, M)`` (default all)."""
        centers = np.asarray(centers_xy, dtype=np.float64)
        if centers.ndim != 3 or centers.shape[-1] != 2:
            raise NavsafeError(f"centers_xy: expected shape (S, M, 2), got {centers.shape}")
        s, m, _ = centers.shape
        headings = np.asarray(headings_rad, dtype=np.float64).reshape(s, m)
        pres = np.ones((s, m), dtype=bool) if present is None else np.asarray(present, dtype=bool).reshape(s, m)
        vel = np.zeros((s, m, 2)) if velocities_mps is None else np.asarray(velocities_mps, dtype=np.float64)
        lengths = np.broadcast_to(np.asarray(lengths_m, dtype=np.float64), (m,))
        widths = np.broadcast_to(np.asarray(widths_m, dtype=np.float64), (m,))
        safe_centers = np.where(pres[..., None], centers, 0.0)
        safe_headings = np.where(pres, headings, 0.0)
        corners = box_corners(safe_centers, safe_headings, lengths[None, :], widths[None, :])
        seen = pres.any(axis=0)
        first = np.where(seen, pres.argmax(axis=0), 0)
        cols = np.arange(m)
        types = tuple(str(t).lower() for t in track_types)
        is_agent = np.array([t in config.agent_types for t in types], dtype=bool)
        first_velocity = np.where(is_agent[:, None], vel[first, cols], 0.0)
        return cls(tuple(track_ids), types, pres, corners, safe_headings[first, cols], first_velocity)

    # ------------------------------------------------------------------ derived, cached
    @property
    def num_steps(self) -> int:
        return self.present.shape[0]

    @property
    def num_tracks(self) -> int:
        return self.present.shape[1]

    @cached_property
    def polygons(self) -> np.ndarray:
        """``(S, M)`` object array of box polygons (None where absent)."""
        rings = np.concatenate([self.corners, self.corners[:, :, :1]], axis=2)
        out = np.empty(self.present.shape, dtype=object)
        if self.present.any():
            out[self.present] = shapely.polygons(rings[self.present])
        return out

    @cached_property
    def centroids(self) -> np.ndarray:
        """``(S, M, 2)`` shapely centroids of the box polygons (NaN where absent)."""
        out = np.full(self.present.shape + (2,), np.nan)
        if self.present.any():
            out[self.present] = shapely.get_coordinates(shapely.centroid(self.polygons[self.present]))
        return out

    def polygons_of(self, t: np.ndarray, j: np.ndarray) -> np.ndarray:
        """``(H,)`` box polygons of the boxes ``(t[h], j[h])`` (None where absent): those of
        :attr:`polygons`, built for these boxes only (scoring needs a few hit boxes, not every box of
        every step), each box once (kept for the next call: a box is hit by many proposals)."""
        if "polygons" in self.__dict__:
            return self.__dict__["polygons"][t, j]
        t, j = np.asarray(t, dtype=np.intp), np.asarray(j, dtype=np.intp)
        built = self._box_table("_box_polygons", lambda: np.empty(self.present.shape, dtype=object))
        polygons, known = built
        present = self.present[t, j]
        todo = present & ~known[t, j]
        if todo.any():
            tt, jj = self._unique_boxes(t[todo], j[todo])
            corners = self.corners[tt, jj]
            polygons[tt, jj] = shapely.polygons(np.concatenate([corners, corners[:, :1]], axis=1))
            known[tt, jj] = True
        out = np.empty(present.shape, dtype=object)  # None where absent, as in :attr:`polygons`
        out[present] = polygons[t[present], j[present]]
        return out

    def centroids_of(self, t: np.ndarray, j: np.ndarray) -> np.ndarray:
        """``(H, 2)`` shapely centroids of the boxes ``(t[h], j[h])`` (NaN where absent): those of
        :attr:`centroids`, computed for these boxes only, each box once (kept for the next call)."""
        if "centroids" in self.__dict__:
            return self.__dict__["centroids"][t, j]
        t, j = np.asarray(t, dtype=np.intp), np.asarray(j, dtype=np.intp)
        centroids, known = self._box_table("_box_centroids", lambda: np.full(self.present.shape + (2,), np.nan))
        present = self.present[t, j]
        todo = present & ~known[t, j]
        if todo.any():
            tt, jj = self._unique_boxes(t[todo], j[todo])
            centroids[tt, jj] = shapely.get_coordinates(shapely.centroid(self.polygons_of(tt, jj)))
            known[tt, jj] = True
        out = np.full(present.shape + (2,), np.nan)  # NaN where absent, as in :attr:`centroids`
        out[present] = centroids[t[present], j[present]]
        return out

    def _box_table(self, name: str, make) -> tuple[np.ndarray, np.ndarray]:
        """``(values (S, M, ...), known (S, M) bool)``: what :meth:`polygons_of` / :meth:`centroids_of`
        have computed so far for this observation."""
        table = self.__dict__.get(name)
        if table is None:
            table = self.__dict__[name] = (make(), np.zeros(self.present.shape, dtype=bool))
        return table

    def _unique_boxes(self, t: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The distinct ``(t, j)`` pairs, in (step, track) order."""
        flat = np.unique(t * self.present.shape[1] + j)
        return np.divmod(flat, self.present.shape[1])

    @cached_property
    def aabbs(self) -> np.ndarray:
        """``(S, M, 4)`` axis-aligned bounds (xmin, ymin, xmax, ymax) of the boxes (NaN where absent)."""
        lo = self.corners.min(axis=2)
        hi = self.corners.max(axis=2)
        return np.concatenate([lo, hi], axis=-1)

    @cached_property
    def frame_cache(self) -> dict:
        """Per-observation cache of derived arrays keyed by their parameters (e.g. envelopes per frame)."""
        return {}

    def is_agent(self, config: PDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
        """``(M,)`` whether the first-sighting type is in nuplan's AGENT_TYPES."""
        return np.array([t in config.agent_types for t in self.track_types], dtype=bool)

    def is_stopped(self, config: PDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
        """``(M,)`` nuplan ``is_track_stopped``: not an Agent, or first-sighting speed <= 0.05 m/s."""
        speed = np.hypot(self.first_velocity_mps[:, 0], self.first_velocity_mps[:, 1])
        return ~self.is_agent(config) | (speed <= config.collision_track_stopped_speed_threshold_mps)
