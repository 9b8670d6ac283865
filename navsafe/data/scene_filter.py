"""NAVSIM scene filters (Hydra YAML) and NAVSIM's scene extraction (spec §1.2).

A filter YAML is what NAVSIM users already have::

    _target_: navsim.common.dataclasses.SceneFilter
    _convert_: 'all'
    num_history_frames: 4
    num_future_frames: 10
    frame_interval: 1
    has_route: true
    max_scenes: null
    log_names: [...]
    tokens: [...]

Keys of later NAVSIM versions (``include_synthetic_scenes``, ``synthetic_scene_tokens``, ...) are
kept in :attr:`SceneFilter.extra` and ignored by the v1.1 extraction. Any other key is an error
that names the file and the nearest known key (a mistyped ``num_history_frame`` is not ignored),
and booleans must be YAML booleans (``has_route: "no"`` is an error, not true).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from navsafe.errors import NavsafeError

NAVSIM_TARGET = "navsim.common.dataclasses.SceneFilter"
_V11_KEYS = ("num_history_frames", "num_future_frames", "frame_interval", "has_route", "max_scenes",
             "log_names", "tokens")


#: keys of NAVSIM v2's SceneFilter: kept in ``extra``, not used by the v1.1 extraction
_LATER_KEYS = ("include_synthetic_scenes", "synthetic_scene_tokens", "all_mapping",
               "reactive_synthetic_initial_tokens", "non_reactive_synthetic_initial_tokens")
_HYDRA_KEYS = ("_target_", "_convert_", "defaults", "data_split", "two_stage_mapping")  # (split-level keys)


class SceneFilterError(NavsafeError):
    """A scene-filter file that cannot be used; the message names the file and key."""


@dataclass(frozen=True)
class SceneFilter:
    """NAVSIM v1.1 ``SceneFilter``. ``frame_interval=None`` means non-overlapping windows."""

    num_history_frames: int = 4
    num_future_frames: int = 10
    frame_interval: int | None = None
    has_route: bool = True
    max_scenes: int | None = None
    log_names: tuple[str, ...] | None = None
    tokens: tuple[str, ...] | None = None
    extra: Mapping[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        for name in ("num_history_frames", "num_future_frames"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < (1 if name == "num_history_frames" else 0):
                raise SceneFilterError(f"SceneFilter.{name}: expected a non-negative int (history >= 1), got {v!r}")
        if self.frame_interval is not None and (not isinstance(self.frame_interval, int) or self.frame_interval < 1):
            raise SceneFilterError(f"SceneFilter.frame_interval: expected a positive int or null, got {self.frame_interval!r}")
        if not isinstance(self.has_route, bool):
            raise SceneFilterError(f"SceneFilter.has_route: expected true or false, got {self.has_route!r}")
        if self.max_scenes is not None and (not isinstance(self.max_scenes, int) or self.max_scenes < 0):
            raise SceneFilterError(f"SceneFilter.max_scenes: expected a non-negative int or null, got {self.max_scenes!r}")
        for name in ("log_names", "tokens"):
            v = getattr(self, name)
            if v is not None:
                if isinstance(v, str):
                    raise SceneFilterError(f"SceneFilter.{name}: expected a list of strings, got a single string")
                object.__setattr__(self, name, tuple(str(x) for x in v))

    @property
    def num_frames(self) -> int:
        return self.num_history_frames + self.num_future_frames

    @property
    def interval(self) -> int:
        return self.num_frames if self.frame_interval is None else self.frame_interval

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"_target_": NAVSIM_TARGET, "_convert_": "all"}
        for key in _V11_KEYS:
            v = getattr(self, key)
            out[key] = list(v) if isinstance(v, tuple) else v
        out.update(self.extra)
        return out


def read_scene_filter(path: str | Path) -> SceneFilter:
    """Read a NAVSIM scene-filter YAML, or a ``train_test_split`` YAML whose ``defaults`` name a
    ``scene_filter`` (resolved in the ``scene_filter/`` folder beside it, as Hydra does)."""
    path = Path(path)
    data = _load_yaml(path)
    if "defaults" in data and not any(k in data for k in _V11_KEYS):
        name = _scene_filter_default(data, path)
        for candidate in (path.parent / "scene_filter" / f"{name}.yaml", path.parent / f"scene_filter_{name}.yaml"):
            if candidate.exists():
                return read_scene_filter(candidate)
        raise SceneFilterError(f"{path}: defaults name scene_filter '{name}', but scene_filter/{name}.yaml is not beside it")
    target = data.get("_target_", NAVSIM_TARGET)
    if target != NAVSIM_TARGET:
        raise SceneFilterError(f"{path}: _target_ is {target!r}, expected {NAVSIM_TARGET}")
    known = (*_V11_KEYS, *_LATER_KEYS, *_HYDRA_KEYS)
    for key in data:
        if key not in known:
            import difflib

            near = difflib.get_close_matches(str(key), known, n=1)
            hint = f"; did you mean {near[0]!r}?" if near else f"; known keys: {', '.join(_V11_KEYS)}"
            raise SceneFilterError(f"{path}: unknown scene-filter key {key!r}{hint}")
    for key in ("include_synthetic_scenes",):
        if key in data and not isinstance(data[key], bool):
            raise SceneFilterError(f"{path}: {key}: expected true or false, got {data[key]!r}")
    kwargs = {k: data[k] for k in _V11_KEYS if k in data}
    extra = {k: v for k, v in data.items() if k in _LATER_KEYS}
    try:
        return SceneFilter(**kwargs, extra=extra)
    except SceneFilterError as exc:
        raise SceneFilterError(f"{path}: {exc}") from None


def read_data_split(path: str | Path) -> str | None:
    """The ``data_split`` (log folder, e.g. ``test``) of a ``train_test_split`` YAML, if any."""
    return _load_yaml(Path(path)).get("data_split")


def _load_yaml(path: Path) -> dict[str, Any]:
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise SceneFilterError(f"{path}: cannot read scene filter ({exc.strerror or exc})") from None
    except yaml.YAMLError as exc:
        raise SceneFilterError(f"{path}: invalid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise SceneFilterError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def _scene_filter_default(data: Mapping[str, Any], path: Path) -> str:
    for entry in data.get("defaults") or []:
        if isinstance(entry, Mapping) and "scene_filter" in entry:
            return str(entry["scene_filter"])
    raise SceneFilterError(f"{path}: defaults do not name a scene_filter")


def write_scene_filter(path: str | Path, scene_filter: SceneFilter) -> Path:
    """Write a filter as NAVSIM's Hydra YAML (readable by NAVSIM and by :func:`read_scene_filter`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(scene_filter.to_dict(), sort_keys=False, default_flow_style=False))
    return path


@dataclass(frozen=True)
class SceneWindow:
    """One extracted scene: frames ``start .. start + num_frames - 1`` of ``log_name``."""

    token: str
    log_name: str
    start: int
    num_frames: int


def extract_windows(
    log_name: str, frames: Sequence[Mapping[str, Any]], scene_filter: SceneFilter
) -> Iterator[SceneWindow]:
    """NAVSIM's ``filter_scenes`` for one log (spec §1.2), without ``max_scenes`` (global).

    1. windows ``frames[i : i + num_frames]`` for ``i = 0, interval, 2 interval, ...``;
    2. drop windows shorter than ``num_frames``;
    3. with ``has_route``, drop windows whose frame ``h - 1`` has empty ``roadblock_ids``;
    4. token = frame ``h - 1``'s token; with ``tokens`` set, keep only listed tokens.
    """
    n, h = scene_filter.num_frames, scene_filter.num_history_frames
    wanted = set(scene_filter.tokens) if scene_filter.tokens is not None else None
    for start in range(0, len(frames), scene_filter.interval):
        if start + n > len(frames):
            break  # windows only get shorter from here on
        current = frames[start + h - 1]
        if scene_filter.has_route and len(current["roadblock_ids"]) == 0:
            continue
        token = str(current["token"])
        if wanted is not None and token not in wanted:
            continue
        yield SceneWindow(token=token, log_name=log_name, start=start, num_frames=n)
