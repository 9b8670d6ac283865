"""High-level writer of nuPlan map GeoPackages, for procedural worlds and test fixtures.

:class:`MapBuilder` collects lanes, roadblocks, connectors and areas given in metres of a chosen
projected CRS (UTM), fills in what can be derived (boundaries, polygons, baseline paths of
connectors, roadblock connectors, road segments, ids) and writes a ``map.gpkg`` with the layers
and columns of the real nuPlan v1.0 maps, geometry stored in EPSG:4326 with the ``meta`` table
naming the UTM zone. :func:`write_maps` writes a whole maps root: the
``nuplan-maps-v1.0.json`` and a ``map.gpkg`` for every one of the 4 nuPlan locations (empty maps
where there is no content), which is what nuplan-devkit's ``GPKGMapsDB`` needs.

Frames: every coordinate given to the builder is *local* metres ``(x east, y north)``; the file
holds ``origin_xy_m + local`` in ``crs`` (reprojected to EPSG:4326). A map read back with
:func:`navsafe.data.map_api.load_map` returns ``origin_xy_m + local`` (UTM metres).

Ids: every object gets a GeoPackage fid, unique across the whole map (so lanes and connectors
never share an id); pass ``id=`` to choose it (a positive integer or its string), or let the
builder take the next free integer. Every ``add_*`` returns the id as a string.

Example::

    b = MapBuilder("us-pa-pittsburgh-hazelwood", origin_xy_m=(589700.0, 4473400.0))
    rb = b.add_roadblock()
    lane = b.add_lane(rb, [(-100, 0), (-8, 0)], width_m=3.5, speed_limit_mps=11.0)
    b.write("maps")  # maps/nuplan-maps-v1.0.json + 4 locations
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon
from shapely.geometry.base import BaseGeometry

from navsafe.data import map_gpkg as gp
from navsafe.data.map_api import (
    IntersectionType,
    LaneConnectorType,
    StopLineType,
    clear_map_cache,
    discrete_path,
)
from navsafe.errors import NavsafeError, NotFoundError

LineLike = LineString | np.ndarray | Sequence[Sequence[float]]
"""A polyline: a shapely LineString or an ``(M, 2)`` array of local ``(x, y)`` metres."""

_MITRE_LIMIT = 4.0
_UNION_SNAP_M = 1e-4


def offset_polyline(xy: np.ndarray, offset_m: float) -> np.ndarray:
    """Offset an ``(M, 2)`` polyline sideways, keeping one output vertex per input vertex.

    Positive ``offset_m`` is to the left of the travel direction. Interior vertices move along
    the angle bisector by ``offset_m / cos(half turn angle)`` (mitre, clipped at 4x).

    Returns:
        ``(M, 2)`` float64 offset polyline.
    """
    xy = np.asarray(xy, dtype=np.float64)
    delta = np.diff(xy, axis=0)
    length = np.linalg.norm(delta, axis=1)
    if (length <= 0.0).any():
        raise NavsafeError("polyline has zero-length segments (repeated vertices)")
    tangent = delta / length[:, None]
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    vertex_normal = np.vstack([normal[:1], normal[:-1] + normal[1:], normal[-1:]])
    vertex_normal /= np.maximum(np.linalg.norm(vertex_normal, axis=1, keepdims=True), 1e-12)
    cos_half = np.ones(xy.shape[0])
    cos_half[1:-1] = np.einsum("ij,ij->i", vertex_normal[1:-1], normal[1:])
    scale = 1.0 / np.clip(cos_half, 1.0 / _MITRE_LIMIT, None)
    return xy + offset_m * scale[:, None] * vertex_normal


def _as_xy(line: LineLike, what: str) -> np.ndarray:
    xy = (
        shapely.get_coordinates(line)
        if isinstance(line, BaseGeometry)
        else np.asarray(line, dtype=np.float64)
    )
    if xy.ndim != 2 or xy.shape[1] < 2 or xy.shape[0] < 2:
        raise NavsafeError(f"{what} must be a LineString or an (M >= 2, 2) array, got shape {xy.shape}")
    xy = np.ascontiguousarray(xy[:, :2], dtype=np.float64)
    if not np.isfinite(xy).all():
        raise NavsafeError(f"{what} has non-finite coordinates")
    return xy


def _as_polygon(polygon: BaseGeometry | Sequence[Sequence[float]] | np.ndarray, what: str) -> BaseGeometry:
    geometry = (
        polygon if isinstance(polygon, BaseGeometry) else Polygon(np.asarray(polygon, dtype=np.float64))
    )
    if geometry.geom_type not in ("Polygon", "MultiPolygon") or geometry.is_empty:
        raise NavsafeError(f"{what} must be a non-empty Polygon or MultiPolygon, got {geometry.geom_type}")
    if not geometry.is_valid:
        raise NavsafeError(f"{what} is not a valid polygon: {shapely.is_valid_reason(geometry)}")
    return geometry


def _union(polygons: Sequence[BaseGeometry]) -> BaseGeometry:
    """Union of touching polygons; closes float slivers between lanes that share a boundary."""
    merged = shapely.union_all(np.asarray(polygons, dtype=object))
    if merged.geom_type == "Polygon":
        return merged
    grown = shapely.buffer(np.asarray(polygons, dtype=object), _UNION_SNAP_M, join_style="mitre")
    snapped = shapely.union_all(grown).buffer(-_UNION_SNAP_M, join_style="mitre")
    return snapped if snapped.geom_type == "Polygon" else merged


def _bezier_connector(start: np.ndarray, end: np.ndarray, spacing_m: float = 1.0) -> np.ndarray:
    """``(M, 2)`` cubic Bezier from pose ``start (3,)`` to pose ``end (3,)``, about ``spacing_m`` apart."""
    chord = float(np.hypot(*(end[:2] - start[:2])))
    if chord <= 0.0:
        raise NavsafeError("a lane connector needs distinct start and end points")
    p0, p3 = start[:2], end[:2]
    p1 = p0 + chord / 3.0 * np.array([math.cos(start[2]), math.sin(start[2])])
    p2 = p3 - chord / 3.0 * np.array([math.cos(end[2]), math.sin(end[2])])
    rough = np.linalg.norm(p1 - p0) + np.linalg.norm(p2 - p1) + np.linalg.norm(p3 - p2)
    n = max(2, math.ceil(0.5 * (chord + rough) / spacing_m) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t**2 * p2 + t**3 * p3


def _turn_type(baseline: np.ndarray) -> LaneConnectorType:
    path = discrete_path(baseline)
    turn = float((path[-1, 2] - path[0, 2] + math.pi) % (2 * math.pi) - math.pi)
    if abs(turn) < math.pi / 6:
        return LaneConnectorType.STRAIGHT
    if abs(turn) > 5 * math.pi / 6:
        return LaneConnectorType.UTURN
    return LaneConnectorType.LEFT if turn > 0 else LaneConnectorType.RIGHT


@dataclass
class _Edge:
    """A lane or a lane connector as given (local metres)."""

    id: int
    parent: int
    baseline: np.ndarray
    width_m: float
    polygon: BaseGeometry | None
    speed_limit_mps: float | None
    left: int | np.ndarray | None
    right: int | np.ndarray | None
    index: int | None = None
    exit_lane: int | None = None
    entry_lane: int | None = None
    stop_lines: tuple[int, ...] = ()
    turn_type: int | None = None


@dataclass
class _Area:
    """A polygon object as given (local metres) plus its extra columns."""

    id: int
    polygon: BaseGeometry | None
    columns: dict[str, object] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class BuiltLayer:
    """One layer ready to write.

    Attributes:
        name: GeoPackage layer name.
        fids: ``(N,)`` int64 fids.
        geometry: ``(N,)`` shapely geometries in the builder's ``crs`` (``origin + local`` metres).
        columns: ``{column: (N,) array}`` in :data:`map_gpkg.NUPLAN_LAYER_SCHEMA` order; INTEGER
            columns with NULLs are ``np.ma.MaskedArray``.
    """

    name: str
    fids: np.ndarray
    geometry: np.ndarray
    columns: dict[str, np.ndarray]


class MapBuilder:
    """Collects a map of one nuPlan location and writes it in the real nuPlan GeoPackage format.

    Args:
        location: one of :data:`map_gpkg.NUPLAN_LOCATIONS` (or any name, with ``crs`` and
            ``location_version`` given).
        crs: projected CRS of the coordinates, e.g. ``"epsg:32617"`` or ``32617`` (default: the
            location's UTM zone).
        origin_xy_m: added to every local coordinate before writing.
        location_version: the location's map version (default: nuplan-maps-v1.0's).
        creator_id: written to every ``creator_id`` column.
    """

    def __init__(
        self,
        location: str,
        *,
        crs: str | int | None = None,
        origin_xy_m: tuple[float, float] = (0.0, 0.0),
        location_version: str | None = None,
        creator_id: str = "navsafe",
    ) -> None:
        if crs is None and location not in gp.NUPLAN_LOCATION_CRS:
            raise NavsafeError(f"crs is required for location '{location}' (not a nuPlan location)")
        if location_version is None and location not in gp.NUPLAN_LOCATION_VERSIONS:
            raise NavsafeError(
                f"location_version is required for location '{location}' (not a nuPlan location)"
            )
        if isinstance(crs, int):
            crs = f"epsg:{crs}"
        self.location = location
        self.crs = str(crs or gp.NUPLAN_LOCATION_CRS[location]).lower()
        self.origin_xy_m = (float(origin_xy_m[0]), float(origin_xy_m[1]))
        self.location_version = location_version or gp.NUPLAN_LOCATION_VERSIONS[location]
        self.creator_id = creator_id
        self._used: dict[int, str] = {}
        self._next_id = 1
        self._roadblocks: dict[int, _Area] = {}
        self._roadblock_connectors: dict[int, _Area] = {}
        self._lanes: dict[int, _Edge] = {}
        self._connectors: dict[int, _Edge] = {}
        self._boundaries: dict[int, np.ndarray] = {}
        self._areas: dict[str, dict[int, _Area]] = {
            name: {}
            for name in (
                gp.LAYER_INTERSECTIONS,
                gp.LAYER_CROSSWALKS,
                gp.LAYER_WALKWAYS,
                gp.LAYER_CARPARK_AREAS,
                gp.LAYER_GENERIC_DRIVABLE_AREAS,
                gp.LAYER_ROAD_SEGMENTS,
                gp.LAYER_STOP_POLYGONS,
            )
        }

    # --- ids ----------------------------------------------------------------------------------

    def _take_id(self, given: int | str | None, table: str) -> int:
        if given is None:
            while self._next_id in self._used:
                self._next_id += 1
            value = self._next_id
        else:
            try:
                value = int(str(given).strip())
            except ValueError:
                raise NavsafeError(f"id must be a positive integer (GeoPackage fid), got {given!r}") from None
            if value <= 0:
                raise NavsafeError(f"id must be a positive integer (GeoPackage fid), got {given!r}")
            if value in self._used:
                raise NavsafeError(f"id {value} is already used by {self._used[value]}")
        self._used[value] = table
        return value

    def _known(self, table: dict[int, object], object_id: int | str, what: str) -> int:
        value = int(str(object_id))
        if value not in table:
            raise NavsafeError(f"unknown {what} id '{object_id}'")
        return value

    def _free_ids(self) -> Iterator[int]:
        """Ids for objects derived at build time; never the same as an id handed out by add_*."""
        candidate = self._next_id
        while True:
            if candidate not in self._used:
                yield candidate
            candidate += 1

    # --- road network -------------------------------------------------------------------------

    def add_roadblock(self, polygon: BaseGeometry | None = None, *, id: int | str | None = None) -> str:
        """Add a roadblock (``lane_groups_polygons``); ``polygon=None``: union of its lanes."""
        poly = None if polygon is None else _as_polygon(polygon, "roadblock polygon")
        value = self._take_id(id, gp.LAYER_LANE_GROUPS)
        self._roadblocks[value] = _Area(value, poly)
        return str(value)

    def add_boundary(self, line: LineLike, *, id: int | str | None = None) -> str:
        """Add a lane boundary polyline (``boundaries``) to share between lanes; returns its id."""
        xy = _as_xy(line, "boundary")
        value = self._take_id(id, gp.LAYER_BOUNDARIES)
        self._boundaries[value] = xy
        return str(value)

    def _boundary_arg(self, boundary: int | str | LineLike | None, what: str) -> int | np.ndarray | None:
        if boundary is None:
            return None
        if isinstance(boundary, (int, str)):
            return self._known(self._boundaries, boundary, "boundary")
        return _as_xy(boundary, what)

    def add_lane(
        self,
        roadblock_id: int | str,
        baseline: LineLike,
        *,
        polygon: BaseGeometry | None = None,
        width_m: float | None = None,
        index: int | None = None,
        speed_limit_mps: float | None = None,
        left_boundary: int | str | LineLike | None = None,
        right_boundary: int | str | LineLike | None = None,
        id: int | str | None = None,
    ) -> str:
        """Add a lane to a roadblock.

        Args:
            roadblock_id: the parent roadblock (lane group).
            baseline: the centre line in travel direction, local metres.
            polygon: the lane polygon; default: the area between the two boundaries.
            width_m: lane width; default ``polygon.area / baseline length``. One of ``polygon``
                and ``width_m`` is required.
            index: 0 = left-most lane of the roadblock; default: the number of lanes added before.
            speed_limit_mps: ``None`` writes NULL.
            left_boundary / right_boundary: a polyline, the id of an :meth:`add_boundary`, or
                ``None`` = the baseline offset by ``width_m / 2`` (shared with the adjacent lane
                where they coincide).
            id: the lane fid (default: next free).
        """
        parent = self._known(self._roadblocks, roadblock_id, "roadblock")
        xy = _as_xy(baseline, "lane baseline")
        poly = None if polygon is None else _as_polygon(polygon, "lane polygon")
        width = self._width(xy, poly, width_m, "lane")
        if index is None:
            index = sum(1 for lane in self._lanes.values() if lane.parent == parent)
        if index < 0:
            raise NavsafeError(f"lane index must be >= 0, got {index}")
        left = self._boundary_arg(left_boundary, "left_boundary")
        right = self._boundary_arg(right_boundary, "right_boundary")
        _check_speed(speed_limit_mps)
        value = self._take_id(id, gp.LAYER_LANES)
        self._lanes[value] = _Edge(
            value, parent, xy, width, poly, speed_limit_mps, left, right, index=int(index)
        )
        return str(value)

    @staticmethod
    def _width(xy: np.ndarray, polygon: BaseGeometry | None, width_m: float | None, what: str) -> float:
        if width_m is not None:
            if not width_m > 0:
                raise NavsafeError(f"{what} width_m must be > 0, got {width_m}")
            return float(width_m)
        if polygon is None:
            raise NavsafeError(f"{what} needs polygon or width_m")
        return float(polygon.area / LineString(xy).length)

    def add_roadblock_connector(
        self,
        from_roadblock_id: int | str,
        to_roadblock_id: int | str,
        *,
        intersection_id: int | str | None = None,
        polygon: BaseGeometry | None = None,
        id: int | str | None = None,
    ) -> str:
        """Add a roadblock connector (``lane_group_connectors``); ``polygon=None``: union of its lanes'."""
        source = self._known(self._roadblocks, from_roadblock_id, "roadblock")
        target = self._known(self._roadblocks, to_roadblock_id, "roadblock")
        intersection = None
        if intersection_id is not None:
            intersection = self._known(self._areas[gp.LAYER_INTERSECTIONS], intersection_id, "intersection")
        poly = None if polygon is None else _as_polygon(polygon, "roadblock connector polygon")
        value = self._take_id(id, gp.LAYER_LANE_GROUP_CONNECTORS)
        self._roadblock_connectors[value] = _Area(
            value, poly, {"from": source, "to": target, "intersection": intersection}
        )
        return str(value)

    def add_lane_connector(
        self,
        from_lane_id: int | str,
        to_lane_id: int | str,
        *,
        baseline: LineLike | None = None,
        roadblock_connector_id: int | str | None = None,
        intersection_id: int | str | None = None,
        polygon: BaseGeometry | None = None,
        width_m: float | None = None,
        speed_limit_mps: float | None = None,
        traffic_light_stop_line_ids: Iterable[int | str] = (),
        left_boundary: int | str | LineLike | None = None,
        right_boundary: int | str | LineLike | None = None,
        turn_type: LaneConnectorType | int | None = None,
        id: int | str | None = None,
    ) -> str:
        """Add a lane connector from the end of one lane to the start of another.

        Args:
            from_lane_id: the upstream lane (written as ``exit_lane_fid``).
            to_lane_id: the downstream lane (written as ``entry_lane_fid``).
            baseline: default: a cubic Bezier between the two lane ends, vertices about 1 m apart.
            roadblock_connector_id: default: the connector between the two lanes' roadblocks
                with this ``intersection_id``, created if there is none yet.
            intersection_id: used only when the roadblock connector is created here.
            polygon / width_m: as :meth:`add_lane`; default width: mean of the two lanes'.
            speed_limit_mps: default: the upstream lane's.
            traffic_light_stop_line_ids: stop polygons of the connector's traffic light, written
                comma-separated to ``traffic_light_stop_line_fids`` (``""`` if none).
            turn_type: ``turn_type_fid``; default from the heading change.
            id: the connector fid (default: next free).
        """
        source = self._lanes[self._known(self._lanes, from_lane_id, "lane")]
        target = self._lanes[self._known(self._lanes, to_lane_id, "lane")]
        if baseline is None:
            start, end = discrete_path(source.baseline)[-1], discrete_path(target.baseline)[0]
            xy = _bezier_connector(start, end)
        else:
            xy = _as_xy(baseline, "lane connector baseline")
        poly = None if polygon is None else _as_polygon(polygon, "lane connector polygon")
        if width_m is None and poly is None:
            width_m = 0.5 * (source.width_m + target.width_m)
        width = self._width(xy, poly, width_m, "lane connector")
        stops = tuple(
            self._known(self._areas[gp.LAYER_STOP_POLYGONS], s, "stop line")
            for s in traffic_light_stop_line_ids
        )
        if roadblock_connector_id is None:
            parent = self._find_or_add_roadblock_connector(source.parent, target.parent, intersection_id)
        else:
            parent = self._known(self._roadblock_connectors, roadblock_connector_id, "roadblock connector")
            rbc = self._roadblock_connectors[parent].columns
            if (rbc["from"], rbc["to"]) != (source.parent, target.parent):
                raise NavsafeError(
                    f"roadblock connector {parent} joins {rbc['from']} -> {rbc['to']}, "
                    f"but the lanes are in {source.parent} -> {target.parent}"
                )
        speed = source.speed_limit_mps if speed_limit_mps is None else speed_limit_mps
        _check_speed(speed)
        left = self._boundary_arg(left_boundary, "left_boundary")
        right = self._boundary_arg(right_boundary, "right_boundary")
        value = self._take_id(id, gp.LAYER_LANE_CONNECTORS)
        self._connectors[value] = _Edge(
            value,
            parent,
            xy,
            width,
            poly,
            speed,
            left,
            right,
            exit_lane=source.id,
            entry_lane=target.id,
            stop_lines=stops,
            turn_type=int(turn_type) if turn_type is not None else int(_turn_type(xy)),
        )
        return str(value)

    def set_roadblock_polygon(self, roadblock_id: int | str, polygon: BaseGeometry) -> None:
        """Replace a roadblock's polygon (e.g. the union of its lanes plus a shoulder)."""
        key = self._known(self._roadblocks, roadblock_id, "roadblock")
        self._roadblocks[key].polygon = _as_polygon(polygon, "roadblock polygon")

    def has_roadblock_polygon(self, roadblock_id: int | str) -> bool:
        return self._roadblocks[self._known(self._roadblocks, roadblock_id, "roadblock")].polygon is not None

    def parent_of(self, edge_id: int | str) -> str:
        """The roadblock of a lane, or the roadblock connector of a lane connector."""
        key = int(edge_id)
        if key in self._lanes:
            return str(self._lanes[key].parent)
        if key in self._connectors:
            return str(self._connectors[key].parent)
        raise NotFoundError(f"no lane or lane connector with id {edge_id}")

    def _find_or_add_roadblock_connector(
        self, source: int, target: int, intersection_id: int | str | None
    ) -> int:
        wanted = None if intersection_id is None else int(str(intersection_id))
        for rbc in self._roadblock_connectors.values():
            if (rbc.columns["from"], rbc.columns["to"], rbc.columns["intersection"]) == (
                source,
                target,
                wanted,
            ):
                return rbc.id
        return int(self.add_roadblock_connector(source, target, intersection_id=intersection_id))

    # --- areas --------------------------------------------------------------------------------

    def _add_area(self, table: str, polygon: BaseGeometry, given: int | str | None, **columns: object) -> str:
        poly = _as_polygon(polygon, f"{table} polygon")
        value = self._take_id(given, table)
        self._areas[table][value] = _Area(value, poly, dict(columns))
        return str(value)

    def add_intersection(
        self,
        polygon: BaseGeometry,
        *,
        is_traffic_light: bool = False,
        intersection_type: IntersectionType | int | None = None,
        id: int | str | None = None,
    ) -> str:
        """Add an intersection polygon (part of DRIVABLE_AREA)."""
        kind = intersection_type
        if kind is None:
            kind = IntersectionType.TRAFFIC_LIGHT if is_traffic_light else IntersectionType.DEFAULT
        return self._add_area(
            gp.LAYER_INTERSECTIONS,
            polygon,
            id,
            intersection_type_fid=int(kind),
            is_traffic_light=int(is_traffic_light),
        )

    def add_crosswalk(
        self, polygon: BaseGeometry, *, is_marked: bool = True, id: int | str | None = None
    ) -> str:
        """Add a crosswalk; its ``lane_fids`` / ``intersection_fids`` are filled in at build time."""
        return self._add_area(gp.LAYER_CROSSWALKS, polygon, id, is_marked=int(is_marked))

    def add_walkway(self, polygon: BaseGeometry, *, id: int | str | None = None) -> str:
        """Add a walkway (sidewalk) polygon."""
        return self._add_area(gp.LAYER_WALKWAYS, polygon, id)

    def add_carpark_area(
        self, polygon: BaseGeometry, *, heading: float = 0.0, id: int | str | None = None
    ) -> str:
        """Add a car park (part of DRIVABLE_AREA); ``heading`` is written as given."""
        return self._add_area(gp.LAYER_CARPARK_AREAS, polygon, id, heading=float(heading))

    def add_generic_drivable_area(self, polygon: BaseGeometry, *, id: int | str | None = None) -> str:
        """Add a generic drivable area (driveway, ...; part of DRIVABLE_AREA)."""
        return self._add_area(gp.LAYER_GENERIC_DRIVABLE_AREAS, polygon, id)

    def add_road_segment(self, polygon: BaseGeometry, *, id: int | str | None = None) -> str:
        """Add a road segment (part of DRIVABLE_AREA).

        If no road segment is added, the build derives them: one per roadblock, plus one per
        roadblock connector that has no intersection.
        """
        return self._add_area(gp.LAYER_ROAD_SEGMENTS, polygon, id)

    def add_stop_line(
        self,
        polygon: BaseGeometry,
        stop_type: StopLineType | int = StopLineType.TRAFFIC_LIGHT,
        *,
        id: int | str | None = None,
    ) -> str:
        """Add a stop polygon with its ``stop_polygon_type_fid``."""
        return self._add_area(gp.LAYER_STOP_POLYGONS, polygon, id, stop_polygon_type_fid=int(stop_type))

    # --- build ----------------------------------------------------------------------------------

    def build(self) -> dict[str, BuiltLayer]:
        """Every layer of the map (not ``meta``), derived parts filled in; repeatable.

        Returns:
            ``{layer name: BuiltLayer}`` in :data:`map_gpkg.NUPLAN_LAYER_SCHEMA` order, rows in
            fid order (the order a GeoPackage reads them back in); geometry in ``crs``
            (``origin_xy_m + local``).
        """
        free = self._free_ids()
        boundary_xy: dict[int, np.ndarray] = dict(self._boundaries)
        boundary_of: dict[tuple[int, str], int] = {}
        polygon_of: dict[int, BaseGeometry] = {}

        def boundary_id(edge: _Edge, side: str, candidates: list[int]) -> int:
            given = edge.left if side == "left" else edge.right
            if isinstance(given, int):
                return given
            xy = (
                given
                if given is not None
                else offset_polyline(edge.baseline, (0.5 if side == "left" else -0.5) * edge.width_m)
            )
            for other in candidates:
                known = boundary_xy[other]
                if known.shape == xy.shape and np.abs(known - xy).max() < 1e-3:
                    return other
            new = next(free)
            boundary_xy[new] = xy
            return new

        for parent in self._roadblocks:
            lanes = sorted(
                (e for e in self._lanes.values() if e.parent == parent), key=lambda e: (e.index, e.id)
            )
            previous_right: list[int] = []
            for lane in lanes:
                boundary_of[(lane.id, "left")] = boundary_id(lane, "left", previous_right)
                boundary_of[(lane.id, "right")] = boundary_id(lane, "right", [])
                previous_right = [boundary_of[(lane.id, "right")]]
        for connector in self._connectors.values():
            for side in ("left", "right"):
                boundary_of[(connector.id, side)] = boundary_id(connector, side, [])
        for edge in (*self._lanes.values(), *self._connectors.values()):
            if edge.polygon is not None:
                polygon_of[edge.id] = edge.polygon
            else:
                left = boundary_xy[boundary_of[(edge.id, "left")]]
                right = boundary_xy[boundary_of[(edge.id, "right")]]
                ring = Polygon(np.vstack([left, right[::-1]]))
                polygon_of[edge.id] = ring if ring.is_valid else shapely.make_valid(ring)
        roadblock_polygon = {
            rb.id: rb.polygon
            if rb.polygon is not None
            else self._union_of(
                [polygon_of[e.id] for e in self._lanes.values() if e.parent == rb.id], f"roadblock {rb.id}"
            )
            for rb in self._roadblocks.values()
        }
        rbc_polygon = {
            rbc.id: rbc.polygon
            if rbc.polygon is not None
            else self._union_of(
                [polygon_of[e.id] for e in self._connectors.values() if e.parent == rbc.id],
                f"roadblock connector {rbc.id}",
            )
            for rbc in self._roadblock_connectors.values()
        }
        baseline_ids = {edge_id: next(free) for edge_id in (*self._lanes, *self._connectors)}
        road_segments = dict(self._areas[gp.LAYER_ROAD_SEGMENTS])
        if not road_segments:
            derived = list(roadblock_polygon.values()) + [
                rbc_polygon[rbc.id]
                for rbc in self._roadblock_connectors.values()
                if rbc.columns["intersection"] is None
            ]
            for poly in derived:
                segment_id = next(free)
                road_segments[segment_id] = _Area(segment_id, poly)

        layers: dict[str, tuple[list[int], list[BaseGeometry], dict[str, list[object]]]] = {}
        lanes = list(self._lanes.values())
        layers[gp.LAYER_LANES] = (
            [e.id for e in lanes],
            [polygon_of[e.id] for e in lanes],
            {
                "lane_fid": [e.id for e in lanes],
                "lane_group_fid": [e.parent for e in lanes],
                "lane_index": [e.index for e in lanes],
                "name": [f"lane_{e.id}" for e in lanes],
                "road_type_fid": [1] * len(lanes),
                "lane_type_fid": [1] * len(lanes),
                "width": [e.width_m for e in lanes],
                "left_offset": [0.5 * e.width_m for e in lanes],
                "right_offset": [0.5 * e.width_m for e in lanes],
                "min_speed": [0.0] * len(lanes),
                "max_speed": [e.speed_limit_mps for e in lanes],
                "stops": [0] * len(lanes),
                "left_boundary_fid": [boundary_of[(e.id, "left")] for e in lanes],
                "right_boundary_fid": [boundary_of[(e.id, "right")] for e in lanes],
                "speed_limit_mps": [e.speed_limit_mps for e in lanes],
                "left_has_reflectors": [0] * len(lanes),
                "right_has_reflectors": [0] * len(lanes),
            },
        )
        roadblocks = list(self._roadblocks.values())
        layers[gp.LAYER_LANE_GROUPS] = (
            [rb.id for rb in roadblocks],
            [roadblock_polygon[rb.id] for rb in roadblocks],
            {"name": [f"lane_group_{rb.id}" for rb in roadblocks]},
        )
        connectors = list(self._connectors.values())
        rbc_columns = {rbc.id: rbc.columns for rbc in self._roadblock_connectors.values()}
        layers[gp.LAYER_LANE_CONNECTORS] = (
            [c.id for c in connectors],
            [LineString(c.baseline) for c in connectors],
            {
                "exit_lane_group_fid": [self._lanes[c.exit_lane].parent for c in connectors],
                "exit_lane_fid": [c.exit_lane for c in connectors],
                "entry_lane_group_fid": [self._lanes[c.entry_lane].parent for c in connectors],
                "entry_lane_fid": [c.entry_lane for c in connectors],
                "lane_group_connector_fid": [c.parent for c in connectors],
                "intersection_fid": [rbc_columns[c.parent]["intersection"] for c in connectors],
                "turn_type_fid": [c.turn_type for c in connectors],
                "bulb_fids": [""] * len(connectors),
                "traffic_light_stop_line_fids": [",".join(map(str, c.stop_lines)) for c in connectors],
                "overlap": [0] * len(connectors),
                "left_has_reflectors": [0] * len(connectors),
                "right_has_reflectors": [0] * len(connectors),
                "speed_limit_mps": [c.speed_limit_mps for c in connectors],
            },
        )
        layers[gp.LAYER_LANE_CONNECTOR_POLYGONS] = (
            [next(free) for _ in connectors],
            [polygon_of[c.id] for c in connectors],
            {
                "lane_connector_fid": [c.id for c in connectors],
                "left_boundary_fid": [boundary_of[(c.id, "left")] for c in connectors],
                "right_boundary_fid": [boundary_of[(c.id, "right")] for c in connectors],
            },
        )
        rbcs = list(self._roadblock_connectors.values())
        layers[gp.LAYER_LANE_GROUP_CONNECTORS] = (
            [r.id for r in rbcs],
            [rbc_polygon[r.id] for r in rbcs],
            {
                "from_lane_group_fid": [r.columns["from"] for r in rbcs],
                "to_lane_group_fid": [r.columns["to"] for r in rbcs],
                "intersection_fid": [r.columns["intersection"] for r in rbcs],
            },
        )
        edges = [*lanes, *connectors]
        layers[gp.LAYER_BASELINE_PATHS] = (
            [baseline_ids[e.id] for e in edges],
            [LineString(e.baseline) for e in edges],
            {
                "path_type_fid": [1] * len(edges),
                "lane_fid": [float(e.id) if e.id in self._lanes else None for e in edges],
                "lane_connector_fid": [float(e.id) if e.id in self._connectors else None for e in edges],
            },
        )
        used_boundaries = sorted(set(boundary_of.values()) | set(self._boundaries))
        layers[gp.LAYER_BOUNDARIES] = (
            used_boundaries,
            [LineString(boundary_xy[b]) for b in used_boundaries],
            {"boundary_type_fid": [1] * len(used_boundaries)},
        )
        for table in (
            gp.LAYER_INTERSECTIONS,
            gp.LAYER_WALKWAYS,
            gp.LAYER_CARPARK_AREAS,
            gp.LAYER_GENERIC_DRIVABLE_AREAS,
            gp.LAYER_STOP_POLYGONS,
        ):
            items = list(self._areas[table].values())
            names = [name for name, _ in gp.NUPLAN_LAYER_SCHEMA[table] if name != "creator_id"]
            layers[table] = (
                [a.id for a in items],
                [a.polygon for a in items],
                {name: [a.columns.get(name) for a in items] for name in names},
            )
        layers[gp.LAYER_CROSSWALKS] = self._crosswalk_rows(polygon_of)
        segments = list(road_segments.values())
        layers[gp.LAYER_ROAD_SEGMENTS] = ([a.id for a in segments], [a.polygon for a in segments], {})

        built: dict[str, BuiltLayer] = {}
        for name, schema in gp.NUPLAN_LAYER_SCHEMA.items():
            fids, geometry, given = layers[name]
            n = len(fids)
            order = np.argsort(
                np.asarray(fids, dtype=np.int64), kind="stable"
            )  # a GeoPackage reads in fid order
            columns = {
                column: _typed(
                    given.get(column, [self.creator_id] * n if column == "creator_id" else [None] * n), kind
                )[order]
                for column, kind in schema
            }
            built[name] = BuiltLayer(
                name=name,
                fids=np.asarray(fids, dtype=np.int64)[order],
                geometry=self._to_crs(geometry)[order] if n else self._to_crs(geometry),
                columns=columns,
            )
        return built

    def _crosswalk_rows(
        self, polygon_of: dict[int, BaseGeometry]
    ) -> tuple[list[int], list[BaseGeometry], dict[str, list[object]]]:
        """Crosswalks with the lanes and intersections they overlap (``lane_fids``, ``intersection_fids``)."""
        items = list(self._areas[gp.LAYER_CROSSWALKS].values())
        lane_ids = list(self._lanes)
        lane_polys = np.asarray([polygon_of[i] for i in lane_ids], dtype=object)
        intersections = list(self._areas[gp.LAYER_INTERSECTIONS].values())
        inter_polys = np.asarray([a.polygon for a in intersections], dtype=object)
        lane_text, inter_text = [], []
        for area in items:
            hit_lanes = (
                shapely.area(shapely.intersection(lane_polys, area.polygon)) > 1e-6 if lane_ids else []
            )
            hit_inter = shapely.intersects(inter_polys, area.polygon) if intersections else []
            lane_text.append(",".join(str(i) for i, h in zip(lane_ids, hit_lanes, strict=True) if h))
            inter_text.append(",".join(str(a.id) for a, h in zip(intersections, hit_inter, strict=True) if h))
        return (
            [a.id for a in items],
            [a.polygon for a in items],
            {
                "intersection_fids": inter_text,
                "lane_fids": lane_text,
                "is_marked": [a.columns["is_marked"] for a in items],
            },
        )

    @staticmethod
    def _union_of(polygons: list[BaseGeometry], what: str) -> BaseGeometry:
        if not polygons:
            raise NavsafeError(f"{what} has no polygon and no lanes to derive one from")
        return _union(polygons)

    def _to_crs(self, geometry: list[BaseGeometry]) -> np.ndarray:
        geoms = np.asarray(geometry, dtype=object) if geometry else np.empty(0, dtype=object)
        if geoms.size == 0 or self.origin_xy_m == (0.0, 0.0):
            return geoms
        origin = np.asarray(self.origin_xy_m)
        return np.asarray(shapely.transform(geoms, lambda xy: xy + origin), dtype=object)

    # --- write ----------------------------------------------------------------------------------

    def gpkg_path(self, maps_root: str | os.PathLike[str]) -> Path:
        """Where :meth:`write` puts this location's ``map.gpkg``."""
        return gp.map_gpkg_path(maps_root, self.location, self.location_version)

    def write_gpkg(self, path: str | os.PathLike[str]) -> Path:
        """Write this map to one ``.gpkg`` (replacing it): ``meta`` first, then every layer."""
        path = Path(path)
        built = self.build()
        if path.exists():
            path.unlink()
        gp.write_meta(path, self.crs, self.location_version)
        for name, layer in built.items():
            gp.write_layer(
                path,
                name,
                layer.geometry,
                layer.columns,
                fids=layer.fids,
                source_crs=self.crs,
                crs=gp.STORAGE_CRS,
            )
        return path

    def write(self, maps_root: str | os.PathLike[str], map_version: str = gp.NUPLAN_MAP_VERSION) -> Path:
        """Write this map into a maps root (see :func:`write_maps`); returns the ``map.gpkg``."""
        write_maps(maps_root, [self], map_version)
        return self.gpkg_path(maps_root)


def _check_speed(speed_limit_mps: float | None) -> None:
    if speed_limit_mps is not None and not (np.isfinite(speed_limit_mps) and speed_limit_mps >= 0):
        raise NavsafeError(f"speed_limit_mps must be a finite value >= 0 or None, got {speed_limit_mps}")


def _typed(values: list[object], kind: str) -> np.ndarray:
    """A list with ``None`` -> typed column: int64 masked array, float64 with NaN, or object str."""
    if kind == "int":
        mask = np.array([v is None for v in values], dtype=bool)
        data = np.array([0 if v is None else int(v) for v in values], dtype=np.int64)
        return np.ma.MaskedArray(data, mask=mask)
    if kind == "float":
        return np.array([np.nan if v is None else float(v) for v in values], dtype=np.float64)
    return np.array([None if v is None else str(v) for v in values], dtype=object)


def write_maps(
    maps_root: str | os.PathLike[str],
    builders: Iterable[MapBuilder],
    map_version: str = gp.NUPLAN_MAP_VERSION,
) -> Path:
    """Write a maps root: each builder's ``map.gpkg``, the json, and empty maps for the rest.

    The json lists all 4 nuPlan locations (versions of the builders, else of an existing json,
    else nuplan-maps-v1.0's); a listed location whose ``map.gpkg`` is missing gets an empty map
    (``meta`` + empty ``lane_connectors``). Clears :func:`map_api.load_map`'s cache.

    Returns:
        The path of ``<maps_root>/<map_version>.json``.
    """
    builders = list(builders)
    locations = [b.location for b in builders]
    if len(set(locations)) != len(locations):
        raise NavsafeError(f"one builder per location, got {locations}")
    versions: dict[str, str] = {}
    try:
        versions.update(gp.read_map_versions(maps_root, map_version))
    except gp.MapFormatError:
        pass
    for builder in builders:
        builder.write_gpkg(builder.gpkg_path(maps_root))
        versions[builder.location] = builder.location_version
    path = gp.write_map_versions(maps_root, versions, map_version, create_missing_maps=True)
    clear_map_cache()
    return path
