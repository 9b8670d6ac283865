"""A NAVSIM data root: where everything under it lives, its synthetic marker, token categories
and scene filters. Every path into a data root is spelled here, once.

Layout::

    ROOT/navsim_logs/<split>/<log_name>.pkl      OpenScene logs (split: test, trainval, ...)
    ROOT/sensor_blobs/<split>/<log_name>/...     camera JPEGs, merged lidar PCDs
    ROOT/maps/                                   nuPlan maps (when NUPLAN_MAPS_ROOT is not set)
    ROOT/scene_filters/<name>.yaml               NAVSIM scene filters: navtest, navtrain, navsafe,
                                                 navval; NAME_all.yaml = every candidate token
    ROOT/metric_cache/                           PDMS metric caches (manifest.json when built)
    ROOT/feature_cache/                          planners' cached input features (centaur's default)
    ROOT/navsafe_world/token_categories.csv      embedded world: token -> category
    ROOT/navsafe_world/scenarios.json            embedded world: category and event window per log
    ROOT/SYNTHETIC.json                          the marker of synthetic data

Real NAVSIM data has the first three (``OPENSCENE_DATA_ROOT``); the embedded world writes all of
them. Every command that reads a root carrying ``SYNTHETIC.json`` says so in its output (tables,
pictures, reports, manifests): :meth:`DataRoot.synthetic_label`.
"""

from __future__ import annotations

import csv
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navsafe.errors import NavsafeError

MARKER_FILE = "SYNTHETIC.json"
LOGS_DIR = "navsim_logs"
SENSOR_BLOBS_DIR = "sensor_blobs"
MAPS_DIR = "maps"
SCENE_FILTERS_DIR = "scene_filters"
METRIC_CACHE_DIR = "metric_cache"
FEATURE_CACHE_DIR = "feature_cache"
WORLD_DIR = "navsafe_world"
TOKEN_CATEGORIES_FILE = "token_categories.csv"
SCENARIOS_FILE = "scenarios.json"
#: NAVSIM split name -> the OpenScene log folder under ``navsim_logs/`` its tokens come from
#: (navsafe is a subset of navtest; navval a validation subset of the trainval logs).
SPLIT_LOGS: dict[str, str] = {"navtest": "test", "navtrain": "trainval", "navsafe": "test", "navval": "trainval"}
SPLIT_NAMES: tuple[str, ...] = tuple(SPLIT_LOGS)
ALL_SUFFIX = "_all"


class DataRootError(NavsafeError):
    """A data root / split / token that cannot be used; the message says what to set."""


@dataclass(frozen=True)
class DataRoot:
    """The folders and files of the data root at ``path`` (see the module); nothing is read until
    asked for."""

    path: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", Path(self.path))

    @classmethod
    def resolve(cls, data_root: str | Path | DataRoot | None) -> DataRoot:
        """``data_root``, else ``$OPENSCENE_DATA_ROOT``; DataRootError when neither is given."""
        if isinstance(data_root, DataRoot):
            return data_root
        root = data_root if data_root is not None else os.environ.get("OPENSCENE_DATA_ROOT")
        if root is None:
            raise DataRootError("no data root: pass --data-root or set OPENSCENE_DATA_ROOT")
        return cls(Path(root))

    def __fspath__(self) -> str:
        return str(self.path)

    def __str__(self) -> str:
        return str(self.path)

    # ------------------------------------------------------------------ logs, sensors, maps
    @property
    def logs_root(self) -> Path:
        return self.path / LOGS_DIR

    def logs_dir(self, split: str) -> Path:
        """``navsim_logs/<split>`` (an OpenScene log folder: ``test``, ``trainval``, ...)."""
        return self.logs_root / split

    def sensor_blobs_dir(self, split: str) -> Path:
        return self.path / SENSOR_BLOBS_DIR / split

    @property
    def maps_dir(self) -> Path:
        return self.path / MAPS_DIR

    def available_splits(self) -> list[str]:
        """The log folders under ``navsim_logs/``."""
        root = self.logs_root
        return sorted(p.name for p in root.iterdir() if p.is_dir()) if root.is_dir() else []

    # ------------------------------------------------------------------ scene filters
    @property
    def scene_filters_dir(self) -> Path:
        return self.path / SCENE_FILTERS_DIR

    def filter_path(self, name: str) -> Path:
        """``scene_filters/<name>.yaml`` (whether or not it exists)."""
        return self.scene_filters_dir / f"{name}.yaml"

    def all_filter_path(self, name: str) -> Path:
        """``scene_filters/<name>_all.yaml``: every candidate token of split ``name``."""
        return self.filter_path(name + ALL_SUFFIX)

    def available_filters(self) -> list[str]:
        """The names of the scene filters under ``scene_filters/``."""
        d = self.scene_filters_dir
        return sorted(p.stem for p in d.glob("*.yaml")) if d.is_dir() else []

    def scene_filter(self, name_or_path: str | Path) -> Path:
        """The YAML of a scene filter given by NAVSIM split name (``navtest``, ``navtrain``,
        ``navsafe``, ``navval``, also ``NAME_all`` or any other ``scene_filters/NAME.yaml``) or by
        path. DataRootError (naming the root and the filters it has) when neither exists."""
        text = str(name_or_path)
        path = Path(name_or_path)
        if path.is_file():
            return path
        if "/" not in text and os.sep not in text and not path.suffix:
            own = self.filter_path(text)
            if own.is_file():
                return own
        have = self.available_filters()
        known = f"scene filters here: {', '.join(have)}" if have else f"no scene filters here ({self.scene_filters_dir} is empty or missing)"
        what = "NAVSIM split" if text.removesuffix(ALL_SUFFIX) in SPLIT_NAMES else "scene filter"
        raise DataRootError(f"{what} {text!r}: no such file, nor {self.filter_path(text).name} in data root {self.path} "
                            f"({known}; split names: {', '.join(SPLIT_NAMES)}; or give a YAML path)")

    def log_split(self, name: str) -> str:
        """The log folder (``test`` / ``trainval``) of NAVSIM split ``name``."""
        try:
            return SPLIT_LOGS[name.removesuffix(ALL_SUFFIX)]
        except KeyError:
            raise DataRootError(f"unknown NAVSIM split {name!r}; known: {', '.join(SPLIT_NAMES)}") from None

    # ------------------------------------------------------------------ metric cache
    @property
    def metric_cache_dir(self) -> Path:
        return self.path / METRIC_CACHE_DIR

    def has_metric_cache(self) -> bool:
        """Whether ``metric_cache/`` holds a built cache (its ``manifest.json``)."""
        return (self.metric_cache_dir / "manifest.json").is_file()

    @property
    def feature_cache_dir(self) -> Path:
        """``feature_cache/``: where planners cache their input features unless told otherwise."""
        return self.path / FEATURE_CACHE_DIR

    # ------------------------------------------------------------------ embedded world sidecars
    @property
    def world_dir(self) -> Path:
        return self.path / WORLD_DIR

    @property
    def token_categories_path(self) -> Path:
        return self.world_dir / TOKEN_CATEGORIES_FILE

    @property
    def scenarios_path(self) -> Path:
        return self.world_dir / SCENARIOS_FILE

    def token_categories(self) -> dict[str, str] | None:
        """``token -> category`` of ``navsafe_world/token_categories.csv`` (category names as the
        table writes them; every spelling of "in no category" as ``ordinary``), or None when the
        root has no such file (real data)."""
        from navsafe.categories import normalise

        path = self.token_categories_path
        if not path.is_file():
            return None
        with path.open(newline="") as fh:
            reader = csv.DictReader(fh)
            missing = {"token", "category"} - set(reader.fieldnames or ())
            if missing:
                raise DataRootError(f"{path}: missing column(s) {', '.join(sorted(missing))}; expected token, category")
            return {row["token"]: normalise(row["category"]) for row in reader}

    def scenarios(self) -> dict[str, Any]:
        """The embedded world's ``navsafe_world/scenarios.json``; FileNotFoundError for other roots."""
        path = self.scenarios_path
        if not path.is_file():
            raise FileNotFoundError(f"{path}: not a world written by 'navsafe world generate'")
        return json.loads(path.read_text())

    # ------------------------------------------------------------------ synthetic marker
    @property
    def marker_path(self) -> Path:
        return self.path / MARKER_FILE

    def marker(self) -> dict[str, Any] | None:
        """The content of ``SYNTHETIC.json``, or None for real data."""
        return read_marker(self.path)

    @property
    def is_synthetic(self) -> bool:
        return self.marker_path.is_file()

    def write_marker(self, info: dict[str, Any]) -> Path:
        return write_marker(self.path, info)

    def synthetic_label(self) -> str | None:
        """A one-line label for outputs made from this root, or None for real data."""
        return synthetic_label(self.path)


def write_marker(data_root: str | Path, info: dict[str, Any]) -> Path:
    """Mark ``data_root`` as synthetic: ``SYNTHETIC.json`` with ``{"synthetic": true, **info}``."""
    path = Path(data_root) / MARKER_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"synthetic": True, **info}, indent=2, sort_keys=True) + "\n")
    return path


def read_marker(data_root: str | Path) -> dict[str, Any] | None:
    """The synthetic marker of ``data_root``, or None for real data."""
    path = Path(data_root) / MARKER_FILE
    if not path.is_file():
        return None
    return json.loads(path.read_text())


def synthetic_label(data_root: str | Path) -> str | None:
    """A one-line label for outputs made from ``data_root``, or None for real data."""
    info = read_marker(data_root)
    if info is None:
        return None
    return f"SYNTHETIC DATA (navsafe embedded world, generator {info.get('generator', '?')}, seed {info.get('seed', '?')})"
