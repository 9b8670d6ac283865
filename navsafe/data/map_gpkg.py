"""Low-level I/O of nuPlan map GeoPackages and of the ``nuplan-maps-v1.0.json`` index.

Layout of a maps root (``$NUPLAN_MAPS_ROOT``)::

    <maps_root>/nuplan-maps-v1.0.json                 {location: {"version": ..., "layers": {}}}
    <maps_root>/<location>/<location_version>/map.gpkg

Frames: a GeoPackage stores geometry in its layer CRS (EPSG:4326 lon/lat in the real maps). The
readers of nuplan-devkit reproject every layer to the UTM system named in the ``meta`` table
(key ``projectedCoordSystem``), and so does :func:`read_layer`: every geometry it returns is in
projected metres (x east, y north). Ids are the GeoPackage fids as strings.

This module knows names and columns only; the semantic map is :mod:`navsafe.data.map_api`, the
high-level writer is :mod:`navsafe.data.map_builder`. Nothing here writes next to a map it reads.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
import shapely

from navsafe.errors import NavsafeError

if TYPE_CHECKING:
    from pyproj import Transformer

NUPLAN_MAP_VERSION = "nuplan-maps-v1.0"
"""The map version NAVSIM and nuPlan use; the index file is ``<maps_root>/<map_version>.json``."""

# nuplan/database/maps_db/gpkg_mapsdb.py: MAP_LOCATIONS (GPKGMapsDB.__init__ loads every one).
NUPLAN_LOCATIONS: tuple[str, ...] = (
    "us-nv-las-vegas-strip",
    "us-ma-boston",
    "us-pa-pittsburgh-hazelwood",
    "sg-one-north",
)

# Location versions of nuplan-maps-v1.0 (gpkg_mapsdb.py docstring of version_names; the same in
# the realformat sample's json).
NUPLAN_LOCATION_VERSIONS: dict[str, str] = {
    "us-nv-las-vegas-strip": "9.15.1915",
    "us-ma-boston": "9.12.1817",
    "us-pa-pittsburgh-hazelwood": "9.17.1937",
    "sg-one-north": "9.17.1964",
}

# UTM zone of each location (the ``projectedCoordSystem`` of its ``meta`` table).
NUPLAN_LOCATION_CRS: dict[str, str] = {
    "us-nv-las-vegas-strip": "epsg:32611",
    "us-ma-boston": "epsg:32619",
    "us-pa-pittsburgh-hazelwood": "epsg:32617",
    "sg-one-north": "epsg:32648",
}

STORAGE_CRS = "EPSG:4326"
"""CRS the real maps (and our writer) store geometry in."""

GPKG_FILE_NAME = "map.gpkg"

# --- layer names ------------------------------------------------------------------------------
# nuplan/common/maps/nuplan_map/nuplan_map.py: NuPlanMap._vector_layer_mapping,
# _LANE_CONNECTOR_POLYGON_LAYER and _initialize_drivable_area; meta from gpkg_mapsdb.py.
LAYER_META = "meta"
LAYER_LANES = "lanes_polygons"
LAYER_LANE_GROUPS = "lane_groups_polygons"
LAYER_LANE_CONNECTORS = "lane_connectors"
LAYER_LANE_CONNECTOR_POLYGONS = "gen_lane_connectors_scaled_width_polygons"
LAYER_LANE_GROUP_CONNECTORS = "lane_group_connectors"
LAYER_BASELINE_PATHS = "baseline_paths"
LAYER_BOUNDARIES = "boundaries"
LAYER_INTERSECTIONS = "intersections"
LAYER_CROSSWALKS = "crosswalks"
LAYER_WALKWAYS = "walkways"
LAYER_CARPARK_AREAS = "carpark_areas"
LAYER_STOP_POLYGONS = "stop_polygons"
LAYER_ROAD_SEGMENTS = "road_segments"
LAYER_GENERIC_DRIVABLE_AREAS = "generic_drivable_areas"

DRIVABLE_AREA_LAYERS: tuple[str, ...] = (
    LAYER_ROAD_SEGMENTS,
    LAYER_INTERSECTIONS,
    LAYER_GENERIC_DRIVABLE_AREAS,
    LAYER_CARPARK_AREAS,
)
"""nuplan_map.py ``_initialize_drivable_area``: DRIVABLE_AREA is ``pd.concat`` of these, in order."""

# --- meta table (gpkg_mapsdb.py load_vector_layer) ------------------------------------------
META_KEY_COLUMN = "key"
META_VALUE_COLUMN = "value"
META_PROJECTED_CRS = "projectedCoordSystem"
META_GEOGRAPHIC_CRS = "geographicCoordSystem"
META_VERSION = "version"

# --- columns nuplan-devkit reads --------------------------------------------------------------
# lane.py (NuPlanLane), lane_connector.py (NuPlanLaneConnector), roadblock.py, roadblock_connector.py,
# stop_line.py, nuplan_map.py (_get_lane, _get_all_lane_connectors), all under
# nuplan/common/maps/nuplan_map/; the fid itself comes from gpkg_mapsdb.py (index cast to str).
NUPLAN_READ_COLUMNS: dict[str, tuple[str, ...]] = {
    LAYER_META: (META_KEY_COLUMN, META_VALUE_COLUMN),
    LAYER_LANES: (
        "lane_fid",
        "lane_group_fid",
        "lane_index",
        "left_boundary_fid",
        "right_boundary_fid",
        "speed_limit_mps",
    ),
    LAYER_LANE_GROUPS: (),
    LAYER_LANE_CONNECTORS: (
        "exit_lane_fid",
        "entry_lane_fid",
        "lane_group_connector_fid",
        "speed_limit_mps",
        "traffic_light_stop_line_fids",
    ),
    LAYER_LANE_CONNECTOR_POLYGONS: ("lane_connector_fid", "left_boundary_fid", "right_boundary_fid"),
    LAYER_LANE_GROUP_CONNECTORS: ("from_lane_group_fid", "to_lane_group_fid", "intersection_fid"),
    LAYER_BASELINE_PATHS: ("lane_fid", "lane_connector_fid"),
    LAYER_BOUNDARIES: (),
    LAYER_INTERSECTIONS: (),
    LAYER_CROSSWALKS: (),
    LAYER_WALKWAYS: (),
    LAYER_CARPARK_AREAS: (),
    LAYER_STOP_POLYGONS: ("stop_polygon_type_fid",),
    LAYER_ROAD_SEGMENTS: (),
    LAYER_GENERIC_DRIVABLE_AREAS: (),
}
"""Layer -> the columns the nuplan-devkit v1.2 map readers use (the fid is implicit)."""

# --- full schema our writer produces ----------------------------------------------------------
# The columns of the real nuPlan v1.0 GeoPackages (as in the realformat sample, which the unmodified
# nuplan-devkit readers accept). Types: "int" INTEGER, "float" REAL, "str" TEXT. ``baseline_paths``
# stores ``lane_fid`` / ``lane_connector_fid`` as REAL because one of the two is NULL in every row.
NUPLAN_LAYER_SCHEMA: dict[str, tuple[tuple[str, str], ...]] = {
    LAYER_LANES: (
        ("lane_fid", "int"),
        ("lane_group_fid", "int"),
        ("lane_index", "int"),
        ("creator_id", "str"),
        ("name", "str"),
        ("road_type_fid", "int"),
        ("lane_type_fid", "int"),
        ("width", "float"),
        ("left_offset", "float"),
        ("right_offset", "float"),
        ("min_speed", "float"),
        ("max_speed", "float"),
        ("stops", "int"),
        ("left_boundary_fid", "int"),
        ("right_boundary_fid", "int"),
        ("speed_limit_mps", "float"),
        ("left_has_reflectors", "int"),
        ("right_has_reflectors", "int"),
        ("from_edge_fid", "str"),
        ("to_edge_fid", "str"),
    ),
    LAYER_LANE_GROUPS: (
        ("creator_id", "str"),
        ("name", "str"),
        ("from_edge_fid", "str"),
        ("to_edge_fid", "str"),
    ),
    LAYER_LANE_CONNECTORS: (
        ("exit_lane_group_fid", "int"),
        ("exit_lane_fid", "int"),
        ("entry_lane_group_fid", "int"),
        ("entry_lane_fid", "int"),
        ("lane_group_connector_fid", "int"),
        ("intersection_fid", "int"),
        ("turn_type_fid", "int"),
        ("bulb_fids", "str"),
        ("traffic_light_stop_line_fids", "str"),
        ("overlap", "int"),
        ("creator_id", "str"),
        ("reflector_side_fid", "str"),
        ("left_has_reflectors", "int"),
        ("right_has_reflectors", "int"),
        ("speed_limit_mps", "float"),
    ),
    LAYER_LANE_CONNECTOR_POLYGONS: (
        ("lane_connector_fid", "int"),
        ("left_boundary_fid", "int"),
        ("right_boundary_fid", "int"),
    ),
    LAYER_LANE_GROUP_CONNECTORS: (
        ("from_lane_group_fid", "int"),
        ("to_lane_group_fid", "int"),
        ("intersection_fid", "int"),
        ("creator_id", "str"),
        ("from_edge_fid", "str"),
        ("to_edge_fid", "str"),
        ("left_boundary_fid", "str"),
        ("right_boundary_fid", "str"),
    ),
    LAYER_BASELINE_PATHS: (
        ("path_type_fid", "int"),
        ("creator_id", "str"),
        ("lane_fid", "float"),
        ("lane_connector_fid", "float"),
    ),
    LAYER_BOUNDARIES: (("boundary_type_fid", "int"), ("creator_id", "str")),
    LAYER_INTERSECTIONS: (
        ("intersection_type_fid", "int"),
        ("is_traffic_light", "int"),
        ("creator_id", "str"),
    ),
    LAYER_CROSSWALKS: (
        ("intersection_fids", "str"),
        ("lane_fids", "str"),
        ("is_marked", "int"),
        ("creator_id", "str"),
    ),
    LAYER_CARPARK_AREAS: (("heading", "float"), ("creator_id", "str")),
    LAYER_WALKWAYS: (("creator_id", "str"),),
    LAYER_STOP_POLYGONS: (("stop_polygon_type_fid", "int"), ("creator_id", "str")),
    LAYER_ROAD_SEGMENTS: (("creator_id", "str"),),
    LAYER_GENERIC_DRIVABLE_AREAS: (("creator_id", "str"),),
}
"""Layer -> ``(column, type)`` in the order of the real maps; every layer is written in this order."""

LAYER_GEOMETRY_TYPES: dict[str, str] = {
    LAYER_LANE_CONNECTORS: "LineString",
    LAYER_BASELINE_PATHS: "LineString",
    LAYER_BOUNDARIES: "LineString",
}
"""Geometry type of the line layers; every other vector layer holds polygons."""


class MapFormatError(NavsafeError):
    """A map file, layer, column or json entry is missing or malformed (one-line message)."""


@dataclass(frozen=True, eq=False)
class GpkgLayer:
    """One GeoPackage layer, read whole.

    Attributes:
        path: the ``.gpkg`` file.
        name: the layer name.
        fids: ``(N,)`` object array of str, the GeoPackage fids.
        geometry: ``(N,)`` object array of shapely geometries (``None`` where NULL) in ``crs``;
            empty ``(0,)`` for attribute tables such as ``meta``.
        columns: ``N`` rows indexed by the fids, one column per attribute field, values as stored.
        crs: the CRS of ``geometry`` (projected after :func:`read_layer`), ``None`` for tables.
    """

    path: Path
    name: str
    fids: np.ndarray
    geometry: np.ndarray
    columns: pd.DataFrame
    crs: str | None

    def __len__(self) -> int:
        return int(self.fids.shape[0])

    def require(self, *column_names: str) -> None:
        """Raise :class:`MapFormatError` naming file, layer and column if a column is absent."""
        for name in column_names:
            if name not in self.columns.columns:
                raise MapFormatError(
                    f"{self.path}: layer '{self.name}' has no column '{name}' "
                    f"(columns: {', '.join(map(str, self.columns.columns)) or 'none'})"
                )

    def ids(self, column: str) -> np.ndarray:
        """``(N,)`` object array: the column as normalised id strings (``None`` where NULL).

        Integer, float (``63101.0``) and text (``"63101"``) ids all become ``"63101"``.
        """
        self.require(column)
        return normalize_ids(self.columns[column])

    def floats(self, column: str) -> np.ndarray:
        """``(N,)`` float64: the column as numbers, NaN where NULL or not numeric."""
        self.require(column)
        return pd.to_numeric(self.columns[column], errors="coerce").to_numpy(
            dtype=np.float64, na_value=np.nan
        )

    def texts(self, column: str) -> np.ndarray:
        """``(N,)`` object array of str: the column as text, ``""`` where NULL."""
        self.require(column)
        values = self.columns[column]
        out = np.full(len(values), "", dtype=object)
        mask = values.notna().to_numpy()
        out[mask] = values[mask].astype(str).to_numpy(dtype=object)
        return out


_INTEGRAL_TEXT = re.compile(r"^[+-]?\d+(\.0*)?$")


def normalize_ids(values: pd.Series | np.ndarray | Sequence[object]) -> np.ndarray:
    """Map ids stored as int, float or text to ``(N,)`` object str (``None`` where NULL or empty)."""
    series = values if isinstance(values, pd.Series) else pd.Series(np.asarray(values, dtype=object))
    out = np.full(len(series), None, dtype=object)
    mask = series.notna().to_numpy()
    if not mask.any():
        return out
    present = series[mask]
    if pd.api.types.is_integer_dtype(present.dtype) or pd.api.types.is_bool_dtype(present.dtype):
        out[mask] = present.astype(np.int64).astype(str).to_numpy(dtype=object)
        return out
    if pd.api.types.is_float_dtype(present.dtype):
        numbers = present.to_numpy(dtype=np.float64)
        integral = numbers == np.round(numbers)
        text = np.where(integral, np.round(numbers).astype(np.int64).astype(str), numbers.astype(str))
        out[mask] = text.astype(object)
        return out
    text = present.astype(str).str.strip().to_numpy(dtype=object)
    integral = np.array([bool(_INTEGRAL_TEXT.match(t)) for t in text], dtype=bool)
    text[integral] = [str(int(float(t))) for t in text[integral]]
    text[text == ""] = None
    out[mask] = text
    return out


@lru_cache(maxsize=16)
def _transformer(source_crs: str, target_crs: str) -> Transformer:
    from pyproj import Transformer

    return Transformer.from_crs(source_crs, target_crs, always_xy=True)


def reproject(geometry: np.ndarray, source_crs: str, target_crs: str) -> np.ndarray:
    """Reproject ``(N,)`` shapely geometries (2D result) in one pyproj call; ``None`` stays ``None``."""
    geometry = np.asarray(geometry, dtype=object)
    if geometry.size == 0 or _same_crs(source_crs, target_crs):
        return geometry
    transformer = _transformer(str(source_crs), str(target_crs))

    def _apply(xy: np.ndarray) -> np.ndarray:
        x, y = transformer.transform(xy[:, 0], xy[:, 1])
        return np.column_stack([x, y])

    return np.asarray(shapely.transform(geometry, _apply), dtype=object)


def _same_crs(a: str, b: str) -> bool:
    return str(a).strip().lower() == str(b).strip().lower()


def _require_file(path: Path) -> None:
    if not path.is_file():
        raise MapFormatError(f"{path}: map file not found")


def list_layers(path: str | os.PathLike[str]) -> list[str]:
    """Names of the layers of a GeoPackage (vector layers and attribute tables)."""
    import pyogrio

    path = Path(path)
    _require_file(path)
    try:
        return [str(name) for name in pyogrio.list_layers(path)[:, 0]]
    except Exception as exc:  # noqa: BLE001 - GDAL's errors for a file that is not a GeoPackage
        raise MapFormatError(f"{path}: not a readable GeoPackage ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})") from None


def read_meta(path: str | os.PathLike[str]) -> dict[str, str]:
    """The ``meta`` table of a map GeoPackage as ``{key: value}``."""
    layer = _read_raw(Path(path), LAYER_META)
    layer.require(META_KEY_COLUMN, META_VALUE_COLUMN)
    keys = layer.columns[META_KEY_COLUMN].astype(str).to_numpy()
    values = layer.texts(META_VALUE_COLUMN)
    return {str(k): str(v) for k, v in zip(keys, values, strict=True)}


def projected_crs(path: str | os.PathLike[str]) -> str:
    """The ``projectedCoordSystem`` of a map GeoPackage (e.g. ``"epsg:32617"``)."""
    meta = read_meta(path)
    if META_PROJECTED_CRS not in meta or not meta[META_PROJECTED_CRS]:
        raise MapFormatError(
            f"{path}: layer '{LAYER_META}' has no row with column '{META_KEY_COLUMN}' "
            f"= '{META_PROJECTED_CRS}'"
        )
    return meta[META_PROJECTED_CRS]


def _read_raw(path: Path, layer: str) -> GpkgLayer:
    import pyogrio.raw

    _require_file(path)
    available = list_layers(path)
    if layer not in available:
        raise MapFormatError(f"{path}: layer '{layer}' is missing (layers: {', '.join(available) or 'none'})")
    try:
        meta, fids, wkb, field_data = pyogrio.raw.read(path, layer=layer, return_fids=True)
    except Exception as exc:  # noqa: BLE001 - a damaged layer
        raise MapFormatError(f"{path}: layer '{layer}' cannot be read ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})") from None
    names = [str(n) for n in meta["fields"]]
    fid_text = np.asarray(fids, dtype=np.int64).astype(str).astype(object)
    columns = pd.DataFrame(
        {name: values for name, values in zip(names, field_data, strict=True)},
        index=pd.Index(fid_text, dtype=object, name="fid"),
    )
    if wkb is None:
        geometry = np.empty(0, dtype=object)
    else:
        geometry = np.asarray(shapely.from_wkb(np.asarray(wkb, dtype=object)), dtype=object)
    return GpkgLayer(
        path=path, name=layer, fids=fid_text, geometry=geometry, columns=columns, crs=meta["crs"]
    )


def read_layer(
    path: str | os.PathLike[str],
    layer: str,
    *,
    target_crs: str | None = None,
    required_columns: Iterable[str] = (),
) -> GpkgLayer:
    """Read one layer and reproject it, as nuplan's ``GPKGMapsDB.load_vector_layer`` does.

    Args:
        path: the ``map.gpkg``.
        layer: layer name, e.g. :data:`LAYER_LANES`.
        target_crs: CRS of the returned geometry; ``None`` = the ``meta`` table's
            ``projectedCoordSystem`` (UTM metres), as nuplan-devkit.
        required_columns: columns that must exist, else :class:`MapFormatError` naming them
            (an empty layer gets them as empty columns).
    Returns:
        The layer with ``geometry`` in ``target_crs``; extra columns are kept untouched.
    """
    path = Path(path)
    raw = _read_raw(path, layer)
    if len(raw) == 0:
        # Nothing is read from an empty layer, so absent columns are no error (the empty
        # ``lane_connectors`` of the real maps' placeholder locations has no columns at all).
        for name in required_columns:
            if name not in raw.columns.columns:
                raw.columns[name] = np.empty(0, dtype=object)
    raw.require(*required_columns)
    if raw.geometry.size == 0 and raw.crs is None:
        return raw
    if raw.crs is None:
        raise MapFormatError(f"{path}: layer '{layer}' has no CRS (needed to reproject its geometry)")
    crs = target_crs if target_crs is not None else projected_crs(path)
    return GpkgLayer(
        path=path,
        name=layer,
        fids=raw.fids,
        geometry=reproject(raw.geometry, raw.crs, crs),
        columns=raw.columns,
        crs=crs,
    )


# --- writing ----------------------------------------------------------------------------------


def _field_arrays(
    columns: Mapping[str, np.ndarray | Sequence[object]], n: int, path: Path, layer: str
) -> tuple[list[str], list[np.ndarray], list[np.ndarray | None]]:
    names: list[str] = []
    data: list[np.ndarray] = []
    masks: list[np.ndarray | None] = []
    for name, values in columns.items():
        if isinstance(values, np.ma.MaskedArray):
            fill = {"i": 0, "u": 0, "b": False, "f": np.nan}.get(values.dtype.kind)
            array = np.asarray(values.filled(fill))
            mask = np.ma.getmaskarray(values)
        else:
            array = np.asarray(values)
            mask = None
            if array.dtype == object and n:
                array, mask = _infer_object_column(array)
        if array.shape != (n,):
            raise NavsafeError(
                f"{path}: layer '{layer}' column '{name}' has shape {array.shape}, expected ({n},)"
            )
        names.append(name)
        data.append(array)
        masks.append(mask if mask is not None and mask.any() else None)
    return names, data, masks


def _infer_object_column(array: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Object column -> (typed array, null mask): ints with ``None`` become int64 + mask."""
    is_null = np.array([v is None for v in array], dtype=bool)
    present = array[~is_null]
    if present.size and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in present):
        typed = np.zeros(array.shape, dtype=np.int64)
        typed[~is_null] = present.astype(np.int64)
        return typed, is_null
    if present.size and all(isinstance(v, (float, np.floating, int, np.integer)) for v in present):
        typed = np.full(array.shape, np.nan)
        typed[~is_null] = present.astype(np.float64)
        return typed, None
    return array, None


def write_layer(
    path: str | os.PathLike[str],
    layer: str,
    geometry: np.ndarray | Sequence[object] | None,
    columns: Mapping[str, np.ndarray | Sequence[object]],
    *,
    fids: np.ndarray | Sequence[int] | None = None,
    source_crs: str | None = None,
    crs: str | None = STORAGE_CRS,
    geometry_type: str | None = None,
) -> None:
    """Append one layer to a GeoPackage (the file is created if absent).

    Args:
        path: the ``.gpkg``.
        layer: layer name.
        geometry: ``(N,)`` shapely geometries in ``source_crs``; ``None`` writes an attribute table.
        columns: ``{name: (N,) array}``; a ``np.ma.MaskedArray`` or an object array of ints with
            ``None`` writes NULLs into an INTEGER column; NaN in a float column is written as NULL.
        fids: ``(N,)`` positive integer fids (default ``1..N``).
        source_crs: CRS of ``geometry`` (default: ``crs``, i.e. no reprojection).
        crs: CRS stored in the file (default EPSG:4326 as the real maps).
        geometry_type: e.g. ``"Polygon"``; default inferred, ``Multi*`` if any geometry is multi.
    """
    import pyogrio.raw

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if geometry is None:
        n = len(next(iter(columns.values()))) if columns else (0 if fids is None else len(fids))
        wkb = None
        geometry_type = None
        crs = None
    else:
        geoms = np.asarray(geometry, dtype=object)
        n = int(geoms.shape[0])
        if source_crs is not None and crs is not None:
            geoms = reproject(geoms, source_crs, crs)
        geometry_type = geometry_type or _infer_geometry_type(geoms, layer)
        wkb = np.asarray(shapely.to_wkb(geoms), dtype=object) if n else np.empty(0, dtype=object)
    names, data, masks = _field_arrays(columns, n, path, layer)
    if fids is not None:
        fid_array = np.asarray(fids, dtype=np.int64)
        if fid_array.shape != (n,) or (fid_array <= 0).any() or len(np.unique(fid_array)) != n:
            raise NavsafeError(f"{path}: layer '{layer}' fids must be {n} unique positive integers")
        names = ["fid", *names]
        data = [fid_array, *data]
        masks = [None, *masks]
    pyogrio.raw.write(
        path,
        wkb,
        data,
        fields=names,
        field_mask=masks if any(m is not None for m in masks) else None,
        layer=layer,
        driver="GPKG",
        geometry_type=geometry_type,
        crs=crs,
        promote_to_multi=bool(geometry_type and geometry_type.startswith("Multi")),
        append=path.exists(),
    )


def _infer_geometry_type(geoms: np.ndarray, layer: str) -> str:
    base = LAYER_GEOMETRY_TYPES.get(layer, "Polygon")
    if geoms.size == 0:
        return base
    type_ids = shapely.get_type_id(geoms)
    multi = {shapely.GeometryType.MULTILINESTRING, shapely.GeometryType.MULTIPOLYGON}
    if np.isin(type_ids, list(multi)).any():
        return f"Multi{base}"
    return base


def write_meta(
    path: str | os.PathLike[str], projected: str, location_version: str, geographic: str = "epsg:4326"
) -> None:
    """Write the ``meta`` attribute table (``key``, ``value``) the readers take the UTM zone from."""
    keys = np.array([META_PROJECTED_CRS, META_GEOGRAPHIC_CRS, META_VERSION], dtype=object)
    values = np.array([projected, geographic, location_version], dtype=object)
    write_layer(path, LAYER_META, None, {META_KEY_COLUMN: keys, META_VALUE_COLUMN: values})


def map_gpkg_path(maps_root: str | os.PathLike[str], location: str, location_version: str) -> Path:
    """``<maps_root>/<location>/<location_version>/map.gpkg`` (gpkg_mapsdb.py ``_get_gpkg_file_path``)."""
    return Path(maps_root) / location / location_version / GPKG_FILE_NAME


def write_empty_map(
    maps_root: str | os.PathLike[str],
    location: str,
    location_version: str | None = None,
    projected: str | None = None,
) -> Path:
    """Write a map with only ``meta`` and an empty ``lane_connectors`` layer (what GPKGMapsDB opens).

    Returns:
        The path of the written ``map.gpkg`` (an existing file there is replaced).
    """
    version = location_version or NUPLAN_LOCATION_VERSIONS.get(location)
    projected = projected or NUPLAN_LOCATION_CRS.get(location)
    if version is None or projected is None:
        raise NavsafeError(
            f"location '{location}' is not a nuPlan location: give location_version and projected"
        )
    path = map_gpkg_path(maps_root, location, version)
    if path.exists():
        path.unlink()
    write_meta(path, projected, version)
    write_layer(path, LAYER_LANE_CONNECTORS, np.empty(0, dtype=object), {}, geometry_type="LineString")
    return path


def map_versions_path(maps_root: str | os.PathLike[str], map_version: str = NUPLAN_MAP_VERSION) -> Path:
    """``<maps_root>/<map_version>.json``."""
    return Path(maps_root) / f"{map_version}.json"


def read_map_versions(
    maps_root: str | os.PathLike[str], map_version: str = NUPLAN_MAP_VERSION
) -> dict[str, str]:
    """Read ``<map_version>.json``: ``{location: location_version}``."""
    path = map_versions_path(maps_root, map_version)
    if not path.is_file():
        raise MapFormatError(f"{path}: map version file not found")
    try:
        content = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as error:
        raise MapFormatError(f"{path}: not valid JSON ({error.msg} at line {error.lineno})") from None
    if not isinstance(content, dict):
        raise MapFormatError(f"{path}: expected an object {{location: {{version, layers}}}}")
    versions: dict[str, str] = {}
    for location, entry in content.items():
        if not isinstance(entry, dict) or "version" not in entry:
            raise MapFormatError(f"{path}: location '{location}' has no 'version'")
        versions[str(location)] = str(entry["version"])
    return versions


def write_map_versions(
    maps_root: str | os.PathLike[str],
    versions: Mapping[str, str] | None = None,
    map_version: str = NUPLAN_MAP_VERSION,
    *,
    create_missing_maps: bool = True,
) -> Path:
    """Write ``<map_version>.json`` listing all 4 nuPlan locations (plus any extra in ``versions``).

    Args:
        maps_root: the maps root.
        versions: ``{location: location_version}``; nuPlan locations not given get their
            nuplan-maps-v1.0 version.
        map_version: name of the json (without ``.json``).
        create_missing_maps: write an empty map (``meta`` + empty ``lane_connectors``) for every
            listed location whose ``map.gpkg`` does not exist, since nuplan's GPKGMapsDB opens them all.
    Returns:
        The path of the json.
    """
    merged = dict(NUPLAN_LOCATION_VERSIONS)
    merged.update(versions or {})
    ordered = sorted(merged)
    content = {location: {"version": merged[location], "layers": {}} for location in ordered}
    path = map_versions_path(maps_root, map_version)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(content, indent=2) + "\n", encoding="utf-8")
    if create_missing_maps:
        for location in ordered:
            if not map_gpkg_path(maps_root, location, merged[location]).exists():
                write_empty_map(maps_root, location, merged[location], NUPLAN_LOCATION_CRS.get(location))
    return path
