"""The nuPlan map as navsafe uses it: semantic layers, lane graph and vectorised spatial queries.

A :class:`NuPlanMap` reads a real nuPlan ``map.gpkg`` (or one written by
:mod:`navsafe.data.map_builder`) with the semantics of nuplan-devkit v1.2's ``NuPlanMap``
(``nuplan/common/maps/nuplan_map/``), without geopandas and without writing anything to disk.

Frames and units: every coordinate is in the map's projected CRS (the ``meta`` table's
``projectedCoordSystem``, UTM metres, x east, y north); headings are radians counter-clockwise
from +x. Ids are GeoPackage fids as strings. Layers are read lazily, once, on first use; each
layer's shapely ``STRtree`` is built once, lazily.

Query semantics (as nuplan-devkit):

* :meth:`NuPlanMap.proximal_ids` - objects whose geometry ``intersects`` the axis-aligned square
  of half-size ``radius_m`` around the point (``get_proximal_map_objects``). For LANE_CONNECTOR
  the geometry is the ``lane_connectors`` centre LineString, as in nuplan.
* :meth:`NuPlanMap.ids_at` - objects whose polygon ``contains`` the point
  (``get_all_map_objects``; for LANE_CONNECTOR the ``gen_lane_connectors_scaled_width_polygons``).
* :meth:`NuPlanMap.is_in_layer` - any polygon ``contains`` the point. DRIVABLE_AREA is the
  concatenation of road_segments, intersections, generic_drivable_areas and carpark_areas.
* :meth:`NuPlanMap.nearest` - the object at the smallest euclidean distance
  (``get_distance_to_nearest_map_object``; 0 inside a polygon), ties go to the first in file order.

Results list ids in file (fid) order, as nuplan's dataframe filters do.
"""

from __future__ import annotations

import dataclasses
import difflib
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from enum import IntEnum
from functools import cached_property, lru_cache
from pathlib import Path

import numpy as np
import pandas as pd
import shapely
from shapely import STRtree
from shapely.geometry.base import BaseGeometry

from navsafe.data import map_gpkg as gp
from navsafe.data.map_gpkg import MapFormatError
from navsafe.errors import NavsafeError, NotFoundError


class MapLayer(IntEnum):
    """Semantic map layers; the values are nuplan's ``SemanticMapLayer`` values (maps_datatypes.py)."""

    LANE = 0
    INTERSECTION = 1
    STOP_LINE = 2
    CROSSWALK = 4
    DRIVABLE_AREA = 5
    LANE_CONNECTOR = 11
    BASELINE_PATHS = 12
    BOUNDARIES = 13
    WALKWAYS = 14
    CARPARK_AREA = 15
    ROADBLOCK = 17
    ROADBLOCK_CONNECTOR = 18


class StopLineType(IntEnum):
    """``stop_polygon_type_fid`` values (nuplan maps_datatypes.py ``StopLineType``)."""

    PED_CROSSING = 0
    STOP_SIGN = 1
    TRAFFIC_LIGHT = 2
    TURN_STOP = 3
    YIELD = 4
    UNKNOWN = 5


class IntersectionType(IntEnum):
    """``intersection_type_fid`` values (nuplan maps_datatypes.py ``IntersectionType``)."""

    DEFAULT = 0
    TRAFFIC_LIGHT = 1
    STOP_SIGN = 2
    LANE_BRANCH = 3
    LANE_MERGE = 4
    PASS_THROUGH = 5


class LaneConnectorType(IntEnum):
    """``turn_type_fid`` values written by our builder (nuplan maps_datatypes.py ``LaneConnectorType``)."""

    STRAIGHT = 0
    LEFT = 1
    RIGHT = 2
    UTURN = 3
    UNKNOWN = 4


MAP_OBJECT_LAYERS: tuple[MapLayer, ...] = (
    MapLayer.LANE,
    MapLayer.LANE_CONNECTOR,
    MapLayer.ROADBLOCK,
    MapLayer.ROADBLOCK_CONNECTOR,
    MapLayer.STOP_LINE,
    MapLayer.CROSSWALK,
    MapLayer.INTERSECTION,
    MapLayer.WALKWAYS,
    MapLayer.CARPARK_AREA,
)
"""Layers with map objects (nuplan_map.py ``get_available_map_objects``)."""

# nuplan_map.py NuPlanMap._vector_layer_mapping (DRIVABLE_AREA: _initialize_drivable_area).
VECTOR_LAYER_NAMES: dict[MapLayer, str] = {
    MapLayer.LANE: gp.LAYER_LANES,
    MapLayer.ROADBLOCK: gp.LAYER_LANE_GROUPS,
    MapLayer.INTERSECTION: gp.LAYER_INTERSECTIONS,
    MapLayer.STOP_LINE: gp.LAYER_STOP_POLYGONS,
    MapLayer.CROSSWALK: gp.LAYER_CROSSWALKS,
    MapLayer.LANE_CONNECTOR: gp.LAYER_LANE_CONNECTORS,
    MapLayer.ROADBLOCK_CONNECTOR: gp.LAYER_LANE_GROUP_CONNECTORS,
    MapLayer.BASELINE_PATHS: gp.LAYER_BASELINE_PATHS,
    MapLayer.BOUNDARIES: gp.LAYER_BOUNDARIES,
    MapLayer.WALKWAYS: gp.LAYER_WALKWAYS,
    MapLayer.CARPARK_AREA: gp.LAYER_CARPARK_AREAS,
}

# Columns our reader needs per layer (a subset of map_gpkg.NUPLAN_READ_COLUMNS: ``lane_fid`` of
# lanes_polygons only duplicates the fid). baseline_paths needs lane_fid or lane_connector_fid.
REQUIRED_COLUMNS: dict[str, tuple[str, ...]] = {
    gp.LAYER_LANES: (
        "lane_group_fid",
        "lane_index",
        "left_boundary_fid",
        "right_boundary_fid",
        "speed_limit_mps",
    ),
    gp.LAYER_LANE_CONNECTORS: gp.NUPLAN_READ_COLUMNS[gp.LAYER_LANE_CONNECTORS],
    gp.LAYER_LANE_CONNECTOR_POLYGONS: gp.NUPLAN_READ_COLUMNS[gp.LAYER_LANE_CONNECTOR_POLYGONS],
    gp.LAYER_LANE_GROUP_CONNECTORS: gp.NUPLAN_READ_COLUMNS[gp.LAYER_LANE_GROUP_CONNECTORS],
    gp.LAYER_STOP_POLYGONS: gp.NUPLAN_READ_COLUMNS[gp.LAYER_STOP_POLYGONS],
}


def discrete_path(line: BaseGeometry | np.ndarray) -> np.ndarray:
    """nuplan's ``discrete_path`` of a polyline: ``(M, 3)`` float64 ``(x, y, heading)``.

    The heading of each vertex points to the next vertex (``arctan2`` of the difference); the last
    vertex repeats the heading of the one before (utils.py ``compute_linestring_heading``).

    Args:
        line: a LineString or an ``(M, 2+)`` array of vertices, ``M >= 2``.
    """
    xy = (
        shapely.get_coordinates(line)
        if isinstance(line, BaseGeometry)
        else np.asarray(line, dtype=np.float64)
    )
    xy = xy[:, :2]
    if xy.shape[0] < 2:
        raise NavsafeError(f"a polyline needs at least 2 vertices, got {xy.shape[0]}")
    delta = np.diff(xy, axis=0)
    heading = np.arctan2(delta[:, 1], delta[:, 0])
    return np.column_stack([xy, np.append(heading, heading[-1])])


def path_length_m(path: np.ndarray) -> float:
    """Length in metres of an ``(M, 2+)`` polyline."""
    xy = np.asarray(path, dtype=np.float64)[:, :2]
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())


def _frozen(array: np.ndarray) -> np.ndarray:
    array = np.asarray(array, dtype=np.float64)
    array.flags.writeable = False
    return array


def _check_path(name: str, value: np.ndarray | None, optional: bool) -> None:
    if value is None and optional:
        return
    if not isinstance(value, np.ndarray) or value.ndim != 2 or value.shape[1] != 3 or value.shape[0] < 2:
        shape = getattr(value, "shape", None)
        raise NavsafeError(f"{name} must be an (M >= 2, 3) array of (x, y, heading), got shape {shape}")


@dataclass(frozen=True, eq=False)
class PolygonObject:
    """A polygon map object (intersection, crosswalk, walkway, car park, drivable-area part).

    ``polygon`` is in the projected map frame (UTM metres).
    """

    id: str
    layer: MapLayer
    polygon: BaseGeometry


@dataclass(frozen=True, eq=False)
class StopLine:
    """A stop polygon; ``stop_type`` is the raw ``stop_polygon_type_fid`` (see :class:`StopLineType`)."""

    id: str
    polygon: BaseGeometry
    stop_type: int | None

    layer = MapLayer.STOP_LINE


@dataclass(frozen=True, eq=False)
class LaneGraphEdge:
    """What lanes and lane connectors share (nuplan ``LaneGraphEdgeMapObject``).

    Attributes:
        id: the lane (connector) fid.
        layer: LANE or LANE_CONNECTOR.
        roadblock_id: parent ROADBLOCK (for a lane) or ROADBLOCK_CONNECTOR (for a connector).
        polygon: the lane polygon (connectors: ``gen_lane_connectors_scaled_width_polygons``).
        baseline_path_id: fid in ``baseline_paths``.
        baseline_path: ``(M, 3)`` float64 ``(x, y, heading)``, nuplan's ``discrete_path``.
        left_boundary_id / right_boundary_id: fids in ``boundaries`` (``None`` if NULL).
        left_boundary / right_boundary: ``(K, 3)`` discrete paths of the boundaries, or ``None``.
        speed_limit_mps: ``None`` where NULL.
        incoming_ids: upstream edges (lanes: connectors entering it; connectors: the lane left).
        outgoing_ids: downstream edges.
    """

    id: str
    layer: MapLayer
    roadblock_id: str | None
    polygon: BaseGeometry | None
    baseline_path_id: str
    baseline_path: np.ndarray
    left_boundary_id: str | None
    left_boundary: np.ndarray | None
    right_boundary_id: str | None
    right_boundary: np.ndarray | None
    speed_limit_mps: float | None
    incoming_ids: tuple[str, ...]
    outgoing_ids: tuple[str, ...]

    def __post_init__(self) -> None:
        _check_path("baseline_path", self.baseline_path, optional=False)
        _check_path("left_boundary", self.left_boundary, optional=True)
        _check_path("right_boundary", self.right_boundary, optional=True)
        if self.speed_limit_mps is not None and not np.isfinite(self.speed_limit_mps):
            raise NavsafeError(f"speed_limit_mps must be finite or None, got {self.speed_limit_mps}")

    @property
    def baseline_length_m(self) -> float:
        """Length of the baseline path in metres."""
        return path_length_m(self.baseline_path)


@dataclass(frozen=True, eq=False)
class Lane(LaneGraphEdge):
    """A lane (``lanes_polygons``); ``index`` 0 is the left-most lane of its roadblock."""

    index: int | None
    adjacent_left_id: str | None
    adjacent_right_id: str | None


@dataclass(frozen=True, eq=False)
class LaneConnector(LaneGraphEdge):
    """A lane connector (``lane_connectors``).

    Attributes:
        traffic_light_stop_line_ids: ids parsed from ``traffic_light_stop_line_fids``.
        stop_line_ids: nuplan's ``stop_lines``: the listed stop polygons that intersect the
            baseline, else the one nearest to the baseline's first point.
        has_traffic_lights: nuplan's ``has_traffic_lights()``: the stored string is non-empty.
    """

    traffic_light_stop_line_ids: tuple[str, ...]
    stop_line_ids: tuple[str, ...]
    has_traffic_lights: bool


@dataclass(frozen=True, eq=False)
class Roadblock:
    """A roadblock (``lane_groups_polygons``) or roadblock connector (``lane_group_connectors``).

    Attributes:
        interior_ids: lanes (connectors) of the block, in file order.
        incoming_ids / outgoing_ids: roadblock connectors entering / leaving a roadblock, or the
            from / to roadblock of a connector.
        intersection_id: the connector's ``intersection_fid`` (``None`` for roadblocks or NULL).
    """

    id: str
    layer: MapLayer
    polygon: BaseGeometry | None
    interior_ids: tuple[str, ...]
    incoming_ids: tuple[str, ...]
    outgoing_ids: tuple[str, ...]
    intersection_id: str | None


MapObject = Lane | LaneConnector | Roadblock | StopLine | PolygonObject


def single_parts(geometry: np.ndarray) -> np.ndarray:
    """``geometry (N,)`` with every MultiPolygon of one part as that Polygon (a layer that holds
    one multi-part polygon is stored ``MULTIPOLYGON`` whole, which wraps every other polygon in
    it); the same shapes, so every predicate and distance is unchanged."""
    geometry = np.asarray(geometry, dtype=object)
    if geometry.size == 0:
        return geometry
    single = (shapely.get_type_id(geometry) == shapely.GeometryType.MULTIPOLYGON) & (
        shapely.get_num_geometries(geometry) == 1)  # NULL geometries: type -1, no parts
    if not single.any():
        return geometry
    out = geometry.copy()
    out[single] = shapely.get_geometry(geometry[single], 0)
    return out


@dataclass(frozen=True, eq=False)
class _GeometrySet:
    """``ids (N,)`` str and ``geometry (N,)`` shapely of one query layer, with a lazy STRtree."""

    ids: np.ndarray
    geometry: np.ndarray

    @cached_property
    def tree(self) -> STRtree:
        return STRtree(self.geometry)

    @cached_property
    def position(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for i, key in enumerate(self.ids.tolist()):
            out.setdefault(key, i)
        return out


def _groups(keys: np.ndarray) -> dict[str, np.ndarray]:
    """``{key: ascending row positions}`` for an ``(N,)`` object array of ids (``None`` skipped)."""
    if keys.size == 0:
        return {}
    series = pd.Series(keys, dtype=object)
    return {str(k): np.sort(v) for k, v in series.groupby(series, sort=False, dropna=True).indices.items()}


def _as_point_array(points_xy: np.ndarray) -> np.ndarray:
    xy = np.asarray(points_xy, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise NavsafeError(f"points_xy must have shape (N, 2), got {xy.shape}")
    return shapely.points(xy)


def _as_point(point_xy: Sequence[float] | np.ndarray) -> shapely.Point:
    xy = np.asarray(point_xy, dtype=np.float64).reshape(-1)
    if xy.shape[0] < 2:
        raise NavsafeError(f"point_xy must be (x, y), got {point_xy!r}")
    return shapely.Point(float(xy[0]), float(xy[1]))


class NuPlanMap:
    """One location of a nuPlan map root, read from its ``map.gpkg``.

    Build it with :func:`load_map`. Geometry is in ``projected_crs`` (UTM metres). Nothing is read
    beyond ``meta`` until a query needs a layer; :meth:`validate` reads everything.
    """

    def __init__(
        self,
        gpkg_path: str | os.PathLike[str],
        location: str,
        location_version: str | None = None,
        map_version: str = gp.NUPLAN_MAP_VERSION,
    ) -> None:
        self._path = Path(gpkg_path)
        self._location = location
        self._location_version = location_version
        self._map_version = map_version
        self._projected_crs = gp.projected_crs(self._path)
        self._layers: dict[str, gp.GpkgLayer] = {}
        self._vector_sets: dict[MapLayer, _GeometrySet] = {}
        self._area_sets: dict[MapLayer, _GeometrySet] = {}
        self._objects: dict[MapLayer, dict[str, MapObject]] = {layer: {} for layer in MapLayer}

    def __reduce__(self) -> tuple[type[NuPlanMap], tuple[Path, str, str | None, str]]:
        """Pickle as the constructor arguments; caches are rebuilt lazily in the receiver."""
        return self.__class__, (self._path, self._location, self._location_version, self._map_version)

    def __repr__(self) -> str:
        return (
            f"NuPlanMap(location={self._location!r}, path={str(self._path)!r}, crs={self._projected_crs!r})"
        )

    # --- metadata -----------------------------------------------------------------------------

    @property
    def location(self) -> str:
        """The nuPlan location name, e.g. ``"us-pa-pittsburgh-hazelwood"`` (nuplan's ``map_name``)."""
        return self._location

    @property
    def location_version(self) -> str | None:
        """The location's map version from the json, e.g. ``"9.17.1937"``."""
        return self._location_version

    @property
    def map_version(self) -> str:
        """The map release, e.g. ``"nuplan-maps-v1.0"``."""
        return self._map_version

    @property
    def gpkg_path(self) -> Path:
        """The ``map.gpkg`` file."""
        return self._path

    @property
    def projected_crs(self) -> str:
        """The projected CRS every returned coordinate is in, e.g. ``"epsg:32617"``."""
        return self._projected_crs

    def validate(self) -> None:
        """Read every layer the API uses; raises :class:`MapFormatError` on the first problem."""
        for name in (
            *VECTOR_LAYER_NAMES.values(),
            gp.LAYER_LANE_CONNECTOR_POLYGONS,
            *gp.DRIVABLE_AREA_LAYERS,
        ):
            self._layer(name)
        self._baseline_rows  # noqa: B018 - checks lane_fid / lane_connector_fid

    # --- raw layers ---------------------------------------------------------------------------

    def _layer(self, name: str) -> gp.GpkgLayer:
        if name not in self._layers:
            raw = gp.read_layer(
                self._path,
                name,
                target_crs=self._projected_crs,
                required_columns=REQUIRED_COLUMNS.get(name, ()),
            )
            self._layers[name] = dataclasses.replace(raw, geometry=single_parts(raw.geometry))
        return self._layers[name]

    def raw_layer(self, name: str) -> gp.GpkgLayer:
        """A GeoPackage layer by name, geometry in ``projected_crs`` (one-part MultiPolygons as
        their Polygon, :func:`single_parts`), all columns as stored."""
        return self._layer(name)

    def _vector(self, layer: MapLayer) -> _GeometrySet:
        """The geometry nuplan queries for ``layer`` (LANE_CONNECTOR: centre LineStrings)."""
        layer = MapLayer(layer)
        if layer not in self._vector_sets:
            if layer == MapLayer.DRIVABLE_AREA:
                parts = [self._layer(name) for name in gp.DRIVABLE_AREA_LAYERS]
                ids = np.concatenate([p.fids for p in parts]) if parts else np.empty(0, dtype=object)
                geometry = np.concatenate([p.geometry for p in parts]) if parts else np.empty(0, dtype=object)
            else:
                raw = self._layer(VECTOR_LAYER_NAMES[layer])
                ids, geometry = raw.fids, raw.geometry
            self._vector_sets[layer] = _GeometrySet(
                np.asarray(ids, dtype=object), np.asarray(geometry, dtype=object)
            )
        return self._vector_sets[layer]

    def _area(self, layer: MapLayer) -> _GeometrySet:
        """The polygons of ``layer`` (LANE_CONNECTOR: the scaled-width polygons, keyed by connector id)."""
        layer = MapLayer(layer)
        if layer != MapLayer.LANE_CONNECTOR:
            return self._vector(layer)
        if layer not in self._area_sets:
            raw = self._layer(gp.LAYER_LANE_CONNECTOR_POLYGONS)
            self._area_sets[layer] = _GeometrySet(raw.ids("lane_connector_fid"), raw.geometry)
        return self._area_sets[layer]

    # --- ids and geometry ---------------------------------------------------------------------

    def layer_ids(self, layer: MapLayer) -> list[str]:
        """All ids of ``layer`` in file order (DRIVABLE_AREA: its 4 source layers in order)."""
        return self._vector(layer).ids.tolist()

    def geometry(self, layer: MapLayer, object_id: str) -> BaseGeometry:
        """The geometry nuplan stores for ``object_id`` (LANE_CONNECTOR: its centre LineString)."""
        geometry_set = self._vector(layer)
        return geometry_set.geometry[self._position(geometry_set, layer, object_id)]

    def polygon(self, layer: MapLayer, object_id: str) -> BaseGeometry:
        """The polygon of ``object_id`` (LANE_CONNECTOR: from gen_lane_connectors_scaled_width_polygons)."""
        geometry_set = self._area(layer)
        return geometry_set.geometry[self._position(geometry_set, layer, object_id)]

    def polygons(self, layer: MapLayer, object_ids: Iterable[str]) -> np.ndarray:
        """``(K,)`` object array of the polygons of ``object_ids``, in the given order."""
        geometry_set = self._area(layer)
        rows = [self._position(geometry_set, layer, str(i)) for i in object_ids]
        return geometry_set.geometry[np.asarray(rows, dtype=np.int64)] if rows else np.empty(0, dtype=object)

    def _position(self, geometry_set: _GeometrySet, layer: MapLayer, object_id: str) -> int:
        try:
            return geometry_set.position[str(object_id)]
        except KeyError:
            raise NotFoundError(
                f"{MapLayer(layer).name} has no object with id '{object_id}' in {self._path}"
            ) from None

    # --- spatial queries ----------------------------------------------------------------------

    def proximal_ids(
        self, point_xy: Sequence[float] | np.ndarray, radius_m: float, layers: Iterable[MapLayer]
    ) -> dict[MapLayer, list[str]]:
        """Ids per layer whose geometry intersects the square ``point +- radius_m`` (axis-aligned).

        nuplan ``get_proximal_map_objects``: the patch is ``box(x - r, y - r, x + r, y + r)``;
        LANE_CONNECTOR uses the ``lane_connectors`` LineStrings.

        Args:
            point_xy: ``(2,)`` x, y in the projected map frame.
            radius_m: half-size of the square.
            layers: layers to query.
        """
        point = _as_point(point_xy)
        patch = shapely.box(point.x - radius_m, point.y - radius_m, point.x + radius_m, point.y + radius_m)
        return {MapLayer(layer): self.ids_intersecting(patch, layer) for layer in layers}

    def ids_intersecting(self, geometry: BaseGeometry, layer: MapLayer) -> list[str]:
        """Ids of ``layer`` whose (nuplan vector-layer) geometry intersects ``geometry``, file order."""
        geometry_set = self._vector(layer)
        hits = np.sort(geometry_set.tree.query(geometry, predicate="intersects"))
        return geometry_set.ids[hits].tolist()

    def ids_at(self, point_xy: Sequence[float] | np.ndarray, layer: MapLayer) -> list[str]:
        """Ids of ``layer`` whose polygon contains the point (nuplan ``get_all_map_objects``)."""
        geometry_set = self._area(layer)
        hits = np.sort(geometry_set.tree.query(_as_point(point_xy), predicate="within"))
        return geometry_set.ids[hits].tolist()

    def is_in_layer(self, point_xy: Sequence[float] | np.ndarray, layer: MapLayer) -> bool:
        """Whether any polygon of ``layer`` contains the point (nuplan ``is_in_layer``).

        For LANE_CONNECTOR the connector polygons are used (nuplan tests its centre LineStrings,
        which practically never contain a point).
        """
        return bool(
            self.is_in_layer_xy(np.asarray(point_xy, dtype=np.float64).reshape(1, -1)[:, :2], layer)[0]
        )

    def is_in_layer_xy(self, points_xy: np.ndarray, layer: MapLayer) -> np.ndarray:
        """Vectorised :meth:`is_in_layer`: ``points_xy (N, 2)`` -> ``(N,)`` bool."""
        points = _as_point_array(points_xy)
        inside = np.zeros(points.shape[0], dtype=bool)
        if points.size:
            hits = self._area(layer).tree.query(points, predicate="within")
            inside[np.unique(hits[0])] = True
        return inside

    def nearest(
        self, point_xy: Sequence[float] | np.ndarray, layer: MapLayer
    ) -> tuple[str | None, float | None]:
        """``(id, distance_m)`` of the nearest object (nuplan ``get_distance_to_nearest_map_object``).

        Distance is 0 inside a polygon; ``(None, None)`` if the layer is empty.
        """
        ids, distances = self.nearest_xy(np.asarray(point_xy, dtype=np.float64).reshape(1, -1)[:, :2], layer)
        if ids[0] is None:
            return None, None
        return str(ids[0]), float(distances[0])

    def nearest_xy(self, points_xy: np.ndarray, layer: MapLayer) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised :meth:`nearest`: ``points_xy (N, 2)`` -> ``ids (N,)`` object, ``distance_m (N,)``.

        Ties go to the first object in file order; an empty layer gives ``None`` / NaN.
        """
        points = _as_point_array(points_xy)
        geometry_set = self._vector(layer)
        ids = np.full(points.shape[0], None, dtype=object)
        distances = np.full(points.shape[0], np.nan)
        if points.size == 0 or geometry_set.ids.size == 0:
            return ids, distances
        (source, target), dist = geometry_set.tree.query_nearest(
            points, return_distance=True, all_matches=True
        )
        order = np.lexsort((target, source))
        first_source, first = np.unique(source[order], return_index=True)
        ids[first_source] = geometry_set.ids[target[order][first]]
        distances[first_source] = dist[order][first]
        return ids, distances

    def nearest_per_layer(
        self, point_xy: Sequence[float] | np.ndarray, layers: Iterable[MapLayer]
    ) -> dict[MapLayer, tuple[str | None, float | None]]:
        """:meth:`nearest` for each layer: ``{layer: (id, distance_m)}``."""
        return {MapLayer(layer): self.nearest(point_xy, layer) for layer in layers}

    # --- lane graph tables (built once, lazily) -------------------------------------------------

    @cached_property
    def _lanes(self) -> dict[str, object]:
        raw = self._layer(gp.LAYER_LANES)
        index = raw.floats("lane_index")
        group = raw.ids("lane_group_fid")
        table: dict[str, object] = {
            "ids": raw.fids,
            "position": {key: i for i, key in enumerate(raw.fids.tolist())},
            "group": group,
            "index": index,
            "left": raw.ids("left_boundary_fid"),
            "right": raw.ids("right_boundary_fid"),
            "speed": raw.floats("speed_limit_mps"),
            "by_group": _groups(group),
        }
        # (group, index) -> lane id, for adjacent lanes (lane.py adjacent_edges: index -+ 1).
        keyed: dict[tuple[str, int], str] = {}
        for lane_id, g, i in zip(raw.fids.tolist(), group.tolist(), index.tolist(), strict=True):
            if g is not None and np.isfinite(i):
                keyed.setdefault((g, int(i)), lane_id)
        table["by_group_index"] = keyed
        return table

    @cached_property
    def _connectors(self) -> dict[str, object]:
        raw = self._layer(gp.LAYER_LANE_CONNECTORS)
        exit_lane = raw.ids("exit_lane_fid")
        entry_lane = raw.ids("entry_lane_fid")
        parent = raw.ids("lane_group_connector_fid")
        polygons = self._layer(gp.LAYER_LANE_CONNECTOR_POLYGONS)
        polygon_ids = polygons.ids("lane_connector_fid")
        return {
            "ids": raw.fids,
            "position": {key: i for i, key in enumerate(raw.fids.tolist())},
            "exit": exit_lane,
            "entry": entry_lane,
            "parent": parent,
            "speed": raw.floats("speed_limit_mps"),
            "stop_text": raw.texts("traffic_light_stop_line_fids"),
            "by_exit": _groups(exit_lane),
            "by_entry": _groups(entry_lane),
            "by_parent": _groups(parent),
            "polygon_position": {
                k: i for i, k in reversed(list(enumerate(polygon_ids.tolist()))) if k is not None
            },
            "polygon_left": polygons.ids("left_boundary_fid"),
            "polygon_right": polygons.ids("right_boundary_fid"),
        }

    @cached_property
    def _roadblock_connectors(self) -> dict[str, object]:
        raw = self._layer(gp.LAYER_LANE_GROUP_CONNECTORS)
        source = raw.ids("from_lane_group_fid")
        target = raw.ids("to_lane_group_fid")
        return {
            "ids": raw.fids,
            "position": {key: i for i, key in enumerate(raw.fids.tolist())},
            "from": source,
            "to": target,
            "intersection": raw.ids("intersection_fid"),
            "by_from": _groups(source),
            "by_to": _groups(target),
        }

    @cached_property
    def _baseline_rows(self) -> dict[str, dict[str, int]]:
        raw = self._layer(gp.LAYER_BASELINE_PATHS)
        present = [c for c in ("lane_fid", "lane_connector_fid") if c in raw.columns.columns]
        if not present:
            raise MapFormatError(
                f"{self._path}: layer '{gp.LAYER_BASELINE_PATHS}' has neither column 'lane_fid' "
                "nor 'lane_connector_fid'"
            )
        rows: dict[str, dict[str, int]] = {"lane_fid": {}, "lane_connector_fid": {}}
        for column in present:
            for i, key in enumerate(raw.ids(column).tolist()):
                if key is not None:
                    rows[column].setdefault(key, i)
        return rows

    @cached_property
    def _boundary_position(self) -> dict[str, int]:
        return {key: i for i, key in enumerate(self._layer(gp.LAYER_BOUNDARIES).fids.tolist())}

    def _baseline(self, owner_column: str, owner_id: str) -> tuple[str, np.ndarray]:
        row = self._baseline_rows[owner_column].get(owner_id)
        if row is None:
            raise MapFormatError(
                f"{self._path}: layer '{gp.LAYER_BASELINE_PATHS}' has no row with column "
                f"'{owner_column}' = {owner_id}"
            )
        raw = self._layer(gp.LAYER_BASELINE_PATHS)
        return raw.fids[row], self._discrete(raw, row)

    def _boundary(self, boundary_id: str | None) -> np.ndarray | None:
        if boundary_id is None:
            return None
        row = self._boundary_position.get(boundary_id)
        if row is None:
            raise MapFormatError(f"{self._path}: layer '{gp.LAYER_BOUNDARIES}' has no fid {boundary_id}")
        return self._discrete(self._layer(gp.LAYER_BOUNDARIES), row)

    def _discrete(self, raw: gp.GpkgLayer, row: int) -> np.ndarray:
        line = raw.geometry[row]
        coords = shapely.get_coordinates(line) if line is not None else np.empty((0, 2))
        if coords.shape[0] < 2:
            raise MapFormatError(
                f"{self._path}: layer '{raw.name}' fid {raw.fids[row]} has fewer than 2 vertices"
            )
        return _frozen(discrete_path(coords))

    @staticmethod
    def _speed(value: float) -> float | None:
        return float(value) if np.isfinite(value) else None

    # --- map objects ----------------------------------------------------------------------------

    def lane(self, lane_id: str) -> Lane:
        """The lane ``lane_id`` (nuplan ``get_map_object(id, LANE)``)."""
        lane_id = str(lane_id)
        cache = self._objects[MapLayer.LANE]
        if lane_id not in cache:
            lanes = self._lanes
            row = lanes["position"].get(lane_id)
            if row is None:
                raise NotFoundError(f"LANE has no object with id '{lane_id}' in {self._path}")
            connectors = self._connectors
            baseline_id, baseline = self._baseline("lane_fid", lane_id)
            group = lanes["group"][row]
            index = lanes["index"][row]
            index_int = int(index) if np.isfinite(index) else None
            keyed = lanes["by_group_index"]
            cache[lane_id] = Lane(
                id=lane_id,
                layer=MapLayer.LANE,
                roadblock_id=group,
                polygon=self._layer(gp.LAYER_LANES).geometry[row],
                baseline_path_id=baseline_id,
                baseline_path=baseline,
                left_boundary_id=lanes["left"][row],
                left_boundary=self._boundary(lanes["left"][row]),
                right_boundary_id=lanes["right"][row],
                right_boundary=self._boundary(lanes["right"][row]),
                speed_limit_mps=self._speed(lanes["speed"][row]),
                incoming_ids=tuple(connectors["ids"][connectors["by_entry"].get(lane_id, [])].tolist()),
                outgoing_ids=tuple(connectors["ids"][connectors["by_exit"].get(lane_id, [])].tolist()),
                index=index_int,
                adjacent_left_id=None if index_int is None else keyed.get((group, index_int - 1)),
                adjacent_right_id=None if index_int is None else keyed.get((group, index_int + 1)),
            )
        return cache[lane_id]

    def lane_connector(self, connector_id: str) -> LaneConnector:
        """The lane connector ``connector_id`` (nuplan ``get_map_object(id, LANE_CONNECTOR)``)."""
        connector_id = str(connector_id)
        cache = self._objects[MapLayer.LANE_CONNECTOR]
        if connector_id not in cache:
            table = self._connectors
            row = table["position"].get(connector_id)
            if row is None:
                raise NotFoundError(f"LANE_CONNECTOR has no object with id '{connector_id}' in {self._path}")
            polygon_row = table["polygon_position"].get(connector_id)
            polygon_layer = self._layer(gp.LAYER_LANE_CONNECTOR_POLYGONS)
            left_id = None if polygon_row is None else table["polygon_left"][polygon_row]
            right_id = None if polygon_row is None else table["polygon_right"][polygon_row]
            baseline_id, baseline = self._baseline("lane_connector_fid", connector_id)
            raw_text = str(table["stop_text"][row])
            listed = tuple(t for t in gp.normalize_ids(raw_text.replace(" ", "").split(",")).tolist() if t)
            cache[connector_id] = LaneConnector(
                id=connector_id,
                layer=MapLayer.LANE_CONNECTOR,
                roadblock_id=table["parent"][row],
                polygon=None if polygon_row is None else polygon_layer.geometry[polygon_row],
                baseline_path_id=baseline_id,
                baseline_path=baseline,
                left_boundary_id=left_id,
                left_boundary=self._boundary(left_id),
                right_boundary_id=right_id,
                right_boundary=self._boundary(right_id),
                speed_limit_mps=self._speed(table["speed"][row]),
                incoming_ids=tuple(x for x in (table["exit"][row],) if x is not None),
                outgoing_ids=tuple(x for x in (table["entry"][row],) if x is not None),
                traffic_light_stop_line_ids=listed,
                stop_line_ids=self._connector_stop_lines(listed, baseline),
                has_traffic_lights=bool(raw_text),
            )
        return cache[connector_id]

    def _connector_stop_lines(self, listed: tuple[str, ...], baseline: np.ndarray) -> tuple[str, ...]:
        """nuplan ``stop_lines``: listed polygons the baseline hits, else the one nearest its start."""
        if not listed:
            return ()
        stops = self._vector(MapLayer.STOP_LINE)
        candidates = [s for s in listed if s in stops.position]
        if not candidates:
            return ()
        polygons = stops.geometry[[stops.position[s] for s in candidates]]
        line = shapely.linestrings(baseline[:, :2])
        hit = shapely.intersects(polygons, line)
        if hit.any():
            return tuple(np.asarray(candidates, dtype=object)[hit].tolist())
        distances = shapely.distance(polygons, shapely.Point(baseline[0, 0], baseline[0, 1]))
        return (candidates[int(np.argmin(distances))],)

    def lane_edge(self, edge_id: str) -> Lane | LaneConnector:
        """The lane or, if no lane has that id, the lane connector ``edge_id``."""
        edge_id = str(edge_id)
        if edge_id in self._lanes["position"]:
            return self.lane(edge_id)
        return self.lane_connector(edge_id)

    def roadblock(self, roadblock_id: str) -> Roadblock:
        """The roadblock (lane group) ``roadblock_id``: interior lanes, incoming / outgoing connectors."""
        roadblock_id = str(roadblock_id)
        cache = self._objects[MapLayer.ROADBLOCK]
        if roadblock_id not in cache:
            geometry_set = self._vector(MapLayer.ROADBLOCK)
            polygon = geometry_set.geometry[self._position(geometry_set, MapLayer.ROADBLOCK, roadblock_id)]
            lanes = self._lanes
            rbc = self._roadblock_connectors
            cache[roadblock_id] = Roadblock(
                id=roadblock_id,
                layer=MapLayer.ROADBLOCK,
                polygon=polygon,
                interior_ids=tuple(lanes["ids"][lanes["by_group"].get(roadblock_id, [])].tolist()),
                incoming_ids=tuple(rbc["ids"][rbc["by_to"].get(roadblock_id, [])].tolist()),
                outgoing_ids=tuple(rbc["ids"][rbc["by_from"].get(roadblock_id, [])].tolist()),
                intersection_id=None,
            )
        return cache[roadblock_id]

    def roadblock_connector(self, connector_id: str) -> Roadblock:
        """The roadblock connector ``connector_id``: interior lane connectors, from / to roadblocks."""
        connector_id = str(connector_id)
        cache = self._objects[MapLayer.ROADBLOCK_CONNECTOR]
        if connector_id not in cache:
            table = self._roadblock_connectors
            row = table["position"].get(connector_id)
            if row is None:
                raise NotFoundError(f"ROADBLOCK_CONNECTOR has no object with id '{connector_id}' in {self._path}")
            connectors = self._connectors
            cache[connector_id] = Roadblock(
                id=connector_id,
                layer=MapLayer.ROADBLOCK_CONNECTOR,
                polygon=self._layer(gp.LAYER_LANE_GROUP_CONNECTORS).geometry[row],
                interior_ids=tuple(connectors["ids"][connectors["by_parent"].get(connector_id, [])].tolist()),
                incoming_ids=tuple(x for x in (table["from"][row],) if x is not None),
                outgoing_ids=tuple(x for x in (table["to"][row],) if x is not None),
                intersection_id=table["intersection"][row],
            )
        return cache[connector_id]

    def stop_line(self, stop_line_id: str) -> StopLine:
        """The stop polygon ``stop_line_id`` with its raw ``stop_polygon_type_fid``."""
        stop_line_id = str(stop_line_id)
        cache = self._objects[MapLayer.STOP_LINE]
        if stop_line_id not in cache:
            geometry_set = self._vector(MapLayer.STOP_LINE)
            row = self._position(geometry_set, MapLayer.STOP_LINE, stop_line_id)
            kind = self._layer(gp.LAYER_STOP_POLYGONS).floats("stop_polygon_type_fid")[row]
            cache[stop_line_id] = StopLine(
                id=stop_line_id,
                polygon=geometry_set.geometry[row],
                stop_type=int(kind) if np.isfinite(kind) else None,
            )
        return cache[stop_line_id]

    def map_object(self, layer: MapLayer, object_id: str) -> MapObject:
        """Any map object by layer and id (nuplan ``get_map_object``)."""
        layer = MapLayer(layer)
        getters = {
            MapLayer.LANE: self.lane,
            MapLayer.LANE_CONNECTOR: self.lane_connector,
            MapLayer.ROADBLOCK: self.roadblock,
            MapLayer.ROADBLOCK_CONNECTOR: self.roadblock_connector,
            MapLayer.STOP_LINE: self.stop_line,
        }
        if layer in getters:
            return getters[layer](object_id)
        cache = self._objects[layer]
        if object_id not in cache:
            cache[object_id] = PolygonObject(
                id=str(object_id), layer=layer, polygon=self.polygon(layer, object_id)
            )
        return cache[object_id]

    # --- routes ---------------------------------------------------------------------------------

    def route_lane_ids(self, roadblock_ids: Iterable[str]) -> list[str]:
        """All interior lanes / lane connectors of the route's roadblocks, in route then file order.

        As NAVSIM's PDM planners load a route: duplicate roadblock ids are dropped (first kept);
        each id is looked up as ROADBLOCK, then as ROADBLOCK_CONNECTOR.
        """
        lane_ids: list[str] = []
        for roadblock_id in dict.fromkeys(str(r) for r in roadblock_ids):
            if roadblock_id in self._vector(MapLayer.ROADBLOCK).position:
                lane_ids.extend(self.roadblock(roadblock_id).interior_ids)
            elif roadblock_id in self._roadblock_connectors["position"]:
                lane_ids.extend(self.roadblock_connector(roadblock_id).interior_ids)
            else:
                raise NotFoundError(
                    f"route id '{roadblock_id}' is neither a ROADBLOCK nor a ROADBLOCK_CONNECTOR "
                    f"in {self._path}"
                )
        return lane_ids

    def centerline(self, lane_ids: Iterable[str]) -> np.ndarray:
        """Concatenated baseline paths of a lane sequence: ``(M, 3)`` float64 ``(x, y, heading)``.

        Paths are concatenated as stored (a shared end / start vertex appears twice), as PDM does
        when it builds its centerline from ``baseline_path.discrete_path``.
        """
        paths = [self.lane_edge(i).baseline_path for i in lane_ids]
        return np.concatenate(paths, axis=0) if paths else np.empty((0, 3))


@lru_cache(maxsize=32)
def _gpkg_of(maps_root: str, location: str, map_version: str) -> tuple[Path, str]:
    """``(map.gpkg path, location version)`` from the maps root's version json (the file is not read)."""
    versions = gp.read_map_versions(maps_root, map_version)
    if location not in versions:
        close = difflib.get_close_matches(location, list(versions), n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise MapFormatError(
            f"{gp.map_versions_path(maps_root, map_version)}: no location '{location}' "
            f"(locations: {', '.join(sorted(versions))}){hint}"
        )
    return Path(gp.map_gpkg_path(maps_root, location, versions[location])), versions[location]


@lru_cache(maxsize=32)
def _load_map_cached(maps_root: str, location: str, map_version: str) -> NuPlanMap:
    path, location_version = _gpkg_of(maps_root, location, map_version)
    return NuPlanMap(path, location, location_version, map_version)


def load_map(maps_root: str | os.PathLike[str], location: str, version: str | None = None) -> NuPlanMap:
    """The map of ``location`` under ``maps_root``, cached per (root, location, version).

    Args:
        maps_root: the folder holding ``<version>.json`` (``$NUPLAN_MAPS_ROOT``).
        location: e.g. ``"us-pa-pittsburgh-hazelwood"`` (a trailing ``.gpkg`` is dropped, as nuplan).
        version: map release, default ``"nuplan-maps-v1.0"``.
    Raises:
        MapFormatError: json or location missing, or ``map.gpkg`` / its ``meta`` unreadable.
    """
    return _load_map_cached(_resolved(str(maps_root)), location.replace(".gpkg", ""), version or gp.NUPLAN_MAP_VERSION)


def map_gpkg_file(maps_root: str | os.PathLike[str], location: str, version: str | None = None) -> Path:
    """The ``map.gpkg`` that :func:`load_map` would open for ``location``, without opening it (what
    a cache's input digest needs: reading the map's ``meta`` costs the GDAL import).

    Raises:
        MapFormatError: the version json or the location is missing.
    """
    return _gpkg_of(_resolved(str(maps_root)), location.replace(".gpkg", ""), version or gp.NUPLAN_MAP_VERSION)[0]


@lru_cache(maxsize=64)
def _resolved(maps_root: str) -> str:
    """``maps_root`` absolute, links resolved (once per root: resolving costs a few system calls,
    and :func:`load_map` is called for every scene)."""
    return str(Path(maps_root).expanduser().resolve())


def clear_map_cache() -> None:
    """Forget every map :func:`load_map` returned (e.g. after rewriting a maps root)."""
    _load_map_cached.cache_clear()
    _gpkg_of.cache_clear()
    _resolved.cache_clear()
