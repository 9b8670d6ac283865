"""NAVSIM v1.1's metric cache (spec §3): the format (:class:`MetricCache`, its file, metadata),
stored without pickle. Building one is :mod:`navsafe.pdms.cache_build`, the ground-truth track
interpolation :mod:`navsafe.pdms.gt_tracks`, a folder of them :mod:`navsafe.pdms.cache_store`
(their names stay importable from here).

:func:`build_metric_cache` does what ``MetricCacheProcessor.compute_metric_cache`` does for one token:

* ``initial_state``: the current frame's global rear-axle pose, logged body velocity and acceleration,
  zeros elsewhere (``(len(State),)``);
* ``trajectory``: PDM-Closed's plan, 51 global rear-axle poses at 0.1 s (t = 0..5 s,
  :func:`navsafe.pdms.pdm_closed.run_pdm_closed`);
* the scoring observation: the annotated boxes of iterations 0..10 (scene frames h-1 .. h+9, 2 Hz)
  interpolated to 51 steps of 0.1 s: per track token (heading unwrapped) linear interpolation at
  every 0.1 s time inside [first, last sighting], absent outside; size and type of the first
  sighting; a track seen once is put unchanged into all 51 steps; no radius filter or cap; no red
  lights;
* the drivable map (ids, types, polygons in NAVSIM's order, +-100 m around the ego centre), the
  corrected route's lane ids and PDM-Closed's centerline.

Storage: one ``<cache>/<log_name>/<token>.nsmc`` per token: a magic line, a JSON header (the
metadata and, per array, its dtype, shape and byte range, the payload's CRC-32) and the arrays'
raw bytes (polygons as WKB bytes concatenated in ``map_polygons_wkb`` with
``map_polygons_offsets``); no pickle. One read per file and ``np.frombuffer`` views (an npz of 15
compressed members cost eval 2.3 ms a token in zip, inflate and ``.npy`` header parsing). Written atomically (temporary file + rename), and
``<cache>/manifest.json`` (token, log, path, navsafe version, config hash; failures with reasons).
The format is described in ``docs/metric_cache.md``.
"""

from __future__ import annotations

import functools
import hashlib
import itertools
import json
import math
import os
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.errors import GEOSException

from navsafe.errors import NavsafeError
from navsafe.pdms.api import ScoringContext
from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.epdms_inputs import EPDMSInputs
from navsafe.pdms.map_context import MapContext
from navsafe.pdms.observation import Observation
from navsafe.pdms.pdm_closed import (
    DEFAULT_PDM_CLOSED,
    PDMClosedConfig,
)
from navsafe.pdms.states import MapLayer, State

FORMAT_NAME = "navsafe-metric-cache"
FORMAT_VERSION = 3  # 3: NAVSIM v2's additions (EPDMS) in every file
#: what the NAVSIM v2 part of a cache holds and how it is built (bumped when either changes: caches of
#: another version are stale and rebuilt, as for the PDMS constants)
EPDMS_INPUTS_VERSION = 1
MANIFEST = "manifest.json"
#: file name suffix of one token's cache
SUFFIX = ".nsmc"
#: first bytes of every cache file; then the header length (uint64, little-endian), the UTF-8 JSON
#: header and the payload (raw array bytes)
MAGIC = b"NAVSAFE-METRIC-CACHE\n"
_HEADER_LEN = struct.Struct("<Q")


ProgressCallback = Callable[[int, int, str], None]


class MetricCacheError(NavsafeError):
    """A token whose metric cache cannot be built or read; the message gives the reason."""


@functools.lru_cache(maxsize=16)
def cache_config_hash(config: PDMSConfig = DEFAULT_CONFIG, pdm: PDMClosedConfig = DEFAULT_PDM_CLOSED) -> str:
    """Hash of everything a cache entry depends on (PDMS constants, PDM-Closed set-up, format). Memoised: both
    configs are frozen."""
    payload = json.dumps(
        {"pdms": config.config_hash(), "pdm_closed": repr(pdm), "format": FORMAT_VERSION,
         "epdms_inputs": EPDMS_INPUTS_VERSION}, sort_keys=True
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


# --------------------------------------------------------------------------------------- the cache
@dataclass(frozen=True, eq=False)
class MetricCache:
    """One token's metric cache (NAVSIM's ``MetricCache``), as arrays. Frames: global, rear axle.

    Attributes:
        token, log_name, map_name: identity; timestamp_us: time of the current frame.
        initial_state: ``(len(State),)`` the initial ego state.
        trajectory_poses: ``(51, 3)`` PDM-Closed's plan (x, y, heading) at ``trajectory_times_us (51,)``.
        track_ids, track_types: ``(M,)`` tokens and type names of the scoring observation's tracks.
        track_present: ``(51, M) bool``; track_centers_xy ``(51, M, 2)``; track_headings_rad ``(51, M)``;
            track_velocities_mps ``(51, M, 2)`` (global; the scorer uses the first present step);
            track_lengths_m, track_widths_m, track_heights_m ``(M,)`` (first sighting).
        map_polygon_ids, map_polygon_types: ``(P,)`` drivable-map tokens and layer names, NAVSIM order;
            map_polygons ``(P,)`` object array of shapely polygons.
        route_lane_ids: the corrected route's lanes and lane connectors (NAVSIM order).
        route_roadblock_ids: the corrected route.
        centerline: ``(K, 3)`` PDM-Closed's discrete centerline (x, y, heading).
        info: PDM-Closed diagnostics (starting lane, centerline lanes, chosen proposal, proposal
            scores, collided tokens) and provenance (navsafe version, config hash).
        epdms: NAVSIM v2's additions for the Extended PDM Score (:class:`EPDMSInputs`); ``None`` in a
            cache built by hand without them (EPDMS then refuses the token).
    """

    token: str
    log_name: str
    map_name: str
    timestamp_us: int
    initial_state: np.ndarray
    trajectory_poses: np.ndarray
    trajectory_times_us: np.ndarray
    track_ids: tuple[str, ...]
    track_types: tuple[str, ...]
    track_present: np.ndarray
    track_centers_xy: np.ndarray
    track_headings_rad: np.ndarray
    track_velocities_mps: np.ndarray
    track_lengths_m: np.ndarray
    track_widths_m: np.ndarray
    track_heights_m: np.ndarray
    map_polygon_ids: tuple[str, ...]
    map_polygon_types: tuple[str, ...]
    map_polygons: np.ndarray
    route_lane_ids: tuple[str, ...]
    route_roadblock_ids: tuple[str, ...]
    centerline: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)
    epdms: EPDMSInputs | None = None

    def __post_init__(self) -> None:
        m = len(self.track_ids)
        s = np.shape(self.track_present)[0] if np.ndim(self.track_present) == 2 else -1
        checks = {
            "initial_state": (np.float64, (len(State),)),
            "trajectory_poses": (np.float64, (None, 3)),
            "trajectory_times_us": (np.int64, (None,)),
            "track_present": (np.bool_, (None, m)),
            "track_centers_xy": (np.float64, (s, m, 2)),
            "track_headings_rad": (np.float64, (s, m)),
            "track_velocities_mps": (np.float64, (s, m, 2)),
            "track_lengths_m": (np.float64, (m,)),
            "track_widths_m": (np.float64, (m,)),
            "track_heights_m": (np.float64, (m,)),
            "centerline": (np.float64, (None, 3)),
        }
        for name, (dtype, shape) in checks.items():
            arr = np.asarray(getattr(self, name), dtype=dtype)
            if arr.ndim != len(shape) or any(
                e is not None and e != a for e, a in zip(shape, arr.shape, strict=False)
            ):
                raise NavsafeError(
                    f"MetricCache.{name} (token {self.token}): expected shape "
                    f"{tuple('n' if e is None else e for e in shape)}, got {arr.shape}"
                )
            arr = arr.copy() if arr.flags.writeable else arr
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if len(self.trajectory_times_us) != len(self.trajectory_poses):
            raise NavsafeError(
                f"MetricCache.trajectory_times_us (token {self.token}): one time per pose expected"
            )
        for name in (
            "track_ids",
            "track_types",
            "map_polygon_ids",
            "map_polygon_types",
            "route_lane_ids",
            "route_roadblock_ids",
        ):
            object.__setattr__(self, name, tuple(str(v) for v in getattr(self, name)))
        if len(self.track_types) != m:
            raise NavsafeError(f"MetricCache.track_types (token {self.token}): expected {m} entries")
        polys = np.empty(len(self.map_polygons), dtype=object)
        polys[:] = list(self.map_polygons)
        object.__setattr__(self, "map_polygons", polys)
        if not (len(self.map_polygon_ids) == len(self.map_polygon_types) == len(polys)):
            raise NavsafeError(f"MetricCache.map_polygon_* (token {self.token}): unequal lengths")
        unknown = set(self.map_polygon_types) - set(MapLayer.__members__)
        if unknown:
            raise NavsafeError(
                f"MetricCache.map_polygon_types (token {self.token}): unknown layers {sorted(unknown)}"
            )

    # ------------------------------------------------------------------ scorer views
    @property
    def num_observation_steps(self) -> int:
        return int(self.track_present.shape[0])

    def observation(self, config: PDMSConfig = DEFAULT_CONFIG) -> Observation:
        """The scoring observation (``PDMObservation`` with 51 occupancy maps)."""
        return Observation.from_boxes(
            self.track_ids,
            self.track_types,
            self.track_centers_xy,
            self.track_headings_rad,
            self.track_lengths_m,
            self.track_widths_m,
            self.track_velocities_mps,
            self.track_present,
            config,
        )

    def map_context(self) -> MapContext:
        """Drivable map, on-route lanes and centerline for the scorer."""
        return MapContext(
            self.map_polygon_ids,
            tuple(MapLayer[t] for t in self.map_polygon_types),
            self.map_polygons,
            frozenset(self.route_lane_ids),
            self.centerline,
        )

    def reference_states(self, config: PDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
        """``(num_poses + 1, len(State))`` the PDM-Closed trajectory sampled as NAVSIM's
        ``get_trajectory_as_array`` (0.1 s from the initial time, int-us truncation, clipped to the
        trajectory; x, y linear over us, heading unwrapped / interpolated / wrapped); other columns 0."""
        from navsafe.pdms.gt_tracks import sample_pose_trajectory

        return sample_pose_trajectory(
            self.trajectory_poses, self.trajectory_times_us, self.timestamp_us, config
        )

    def scoring_context(self, config: PDMSConfig = DEFAULT_CONFIG) -> ScoringContext:
        """The :class:`~navsafe.pdms.api.ScoringContext` for ``navsafe.pdms.api.score_trajectories``."""
        return ScoringContext(
            self.initial_state,
            self.reference_states(config),
            self.observation(config),
            self.map_context(),
            int(self.timestamp_us),
            config,
        )

    # ------------------------------------------------------------------ storage
    def metadata(self) -> dict[str, Any]:
        """The JSON part of the file: identity, ids, types and PDM-Closed's ``info``."""
        return {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "token": self.token,
            "log_name": self.log_name,
            "map_name": self.map_name,
            "timestamp_us": int(self.timestamp_us),
            "track_ids": list(self.track_ids),
            "track_types": list(self.track_types),
            "map_polygon_ids": list(self.map_polygon_ids),
            "map_polygon_types": list(self.map_polygon_types),
            "route_lane_ids": list(self.route_lane_ids),
            "route_roadblock_ids": list(self.route_roadblock_ids),
            "info": self.info,
            "epdms": self.epdms.metadata() if self.epdms is not None else None,
        }

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Every array field as a plain (non-object) numpy array, polygons as WKB bytes."""
        wkb = [bytes(b) for b in shapely.to_wkb(self.map_polygons)] if len(self.map_polygons) else []
        offsets = np.cumsum([0] + [len(b) for b in wkb]).astype(np.int64)
        return {
            "initial_state": self.initial_state,
            "trajectory_poses": self.trajectory_poses,
            "trajectory_times_us": self.trajectory_times_us,
            "track_present": self.track_present,
            "track_centers_xy": self.track_centers_xy,
            "track_headings_rad": self.track_headings_rad,
            "track_velocities_mps": self.track_velocities_mps,
            "track_lengths_m": self.track_lengths_m,
            "track_widths_m": self.track_widths_m,
            "track_heights_m": self.track_heights_m,
            "map_polygons_wkb": np.frombuffer(b"".join(wkb), dtype=np.uint8),
            "map_polygons_offsets": offsets,
            "centerline": self.centerline,
            **(self.epdms.to_arrays() if self.epdms is not None else {}),
        }

    def to_bytes(self) -> bytes:
        """The file's bytes: :data:`MAGIC`, header length, JSON header, raw payload (uncompressed:
        the doubles of polygons and tracks shrink by 30 % only, and inflating them cost eval 0.4 ms
        a token; a CRC-32 in the header catches damage instead of zlib's)."""
        index, chunks, offset = [], [], 0
        for name, arr in self.to_arrays().items():
            a = np.ascontiguousarray(arr)
            index.append({"name": name, "dtype": a.dtype.str, "shape": list(a.shape), "offset": offset,
                          "nbytes": int(a.nbytes)})
            chunks.append(a.tobytes())
            offset += a.nbytes
        payload = b"".join(chunks)
        header = json.dumps({**self.metadata(), "arrays": index, "payload_nbytes": offset,
                             "payload_crc32": zlib.crc32(payload)}, sort_keys=True).encode("utf-8")
        return MAGIC + _HEADER_LEN.pack(len(header)) + header + payload

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write to ``path`` atomically (a temporary file in the same folder, then ``os.replace``)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.parent / f".{path.name}.{os.getpid()}.tmp"
        try:
            with open(tmp, "wb") as fh:  # no fsync (1.2 ms a file): a file torn by a power cut fails
                fh.write(self.to_bytes())  # its size / CRC-32 check on load and is rebuilt
            os.replace(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> MetricCache:
        """Read a file written by :meth:`save` (no pickle)."""
        path = Path(path)
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise MetricCacheError(f"{path}: not a readable metric cache ({exc})") from None
        meta, raw = _split_header(path, data)
        if len(raw) != meta.get("payload_nbytes"):
            raise MetricCacheError(f"{path}: payload has {len(raw)} bytes, header says {meta.get('payload_nbytes')}")
        if zlib.crc32(raw) != meta.get("payload_crc32"):
            raise MetricCacheError(f"{path}: corrupt payload (CRC-32 mismatch)")
        arrays: dict[str, np.ndarray] = {}
        try:
            for item in meta["arrays"]:
                dtype, shape = np.dtype(item["dtype"]), tuple(int(n) for n in item["shape"])
                count, offset = math.prod(shape), int(item["offset"])
                if dtype.hasobject or count * dtype.itemsize != item["nbytes"] or offset + item["nbytes"] > len(raw):
                    raise NavsafeError(f"array {item['name']!r} does not fit the payload")
                arrays[item["name"]] = np.frombuffer(raw, dtype, count, offset).reshape(shape)
        except (KeyError, TypeError, ValueError) as exc:
            raise MetricCacheError(f"{path}: invalid array index ({exc})") from None
        try:
            blob = arrays.pop("map_polygons_wkb").tobytes()
            offsets = arrays.pop("map_polygons_offsets")
            epdms = EPDMSInputs.from_arrays(meta["epdms"], arrays) if meta.get("epdms") is not None else None
            polygons = (
                shapely.from_wkb([blob[a:b] for a, b in itertools.pairwise(offsets)])
                if len(offsets) > 1
                else np.empty(0, dtype=object)
            )
            return cls(
                token=meta["token"],
                log_name=meta["log_name"],
                map_name=meta["map_name"],
                timestamp_us=int(meta["timestamp_us"]),
                track_ids=tuple(meta["track_ids"]),
                track_types=tuple(meta["track_types"]),
                map_polygon_ids=tuple(meta["map_polygon_ids"]),
                map_polygon_types=tuple(meta["map_polygon_types"]),
                map_polygons=polygons,
                route_lane_ids=tuple(meta["route_lane_ids"]),
                route_roadblock_ids=tuple(meta["route_roadblock_ids"]),
                info=meta.get("info", {}),
                epdms=epdms,
                **arrays,
            )
        except (KeyError, TypeError, GEOSException, NavsafeError) as exc:
            raise MetricCacheError(f"{path}: incomplete metric cache ({type(exc).__name__}: {exc})") from None


def _split_header(path: Path, data: bytes) -> tuple[dict[str, Any], bytes]:
    """``(header, payload bytes)`` of a cache file's bytes; :class:`MetricCacheError` unless it is
    one of this format and version."""
    start = len(MAGIC) + _HEADER_LEN.size
    if not data.startswith(MAGIC) or len(data) < start:
        raise MetricCacheError(f"{path}: not a metric cache file (no {FORMAT_NAME} magic)")
    (n,) = _HEADER_LEN.unpack_from(data, len(MAGIC))
    try:
        meta = json.loads(data[start:start + n].decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise MetricCacheError(f"{path}: invalid header ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME or meta.get("format_version") != FORMAT_VERSION:
        got = meta.get("format_version") if isinstance(meta, dict) else None
        raise MetricCacheError(f"{path}: format version {got}, expected {FORMAT_NAME} v{FORMAT_VERSION}")
    return meta, data[start + n:]


def read_metadata(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Only the JSON header of a cache file (cheap: the payload is not decompressed)."""
    path = Path(path)
    with open(path, "rb") as fh:
        head = fh.read(len(MAGIC) + _HEADER_LEN.size)
        if not head.startswith(MAGIC) or len(head) < len(MAGIC) + _HEADER_LEN.size:
            raise MetricCacheError(f"{path}: not a metric cache file (no {FORMAT_NAME} magic)")
        (n,) = _HEADER_LEN.unpack_from(head, len(MAGIC))
        meta, _ = _split_header(path, head + fh.read(n))
    return {k: v for k, v in meta.items() if k not in ("arrays", "payload_nbytes")}


# the build and store halves live in their own modules; these names stay importable from here
_MOVED = {"build_metric_cache": "navsafe.pdms.cache_build", "BuildReport": "navsafe.pdms.cache_store",
          "MetricCacheStore": "navsafe.pdms.cache_store", "input_digest": "navsafe.pdms.cache_store",
          "interpolate_gt_tracks": "navsafe.pdms.gt_tracks", "InterpolatedTracks": "navsafe.pdms.gt_tracks",
          "sample_pose_trajectory": "navsafe.pdms.gt_tracks"}


def __getattr__(name: str):
    if name in _MOVED:
        import importlib

        return getattr(importlib.import_module(_MOVED[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
