"""The map side of the scoring inputs: NAVSIM's ``PDMDrivableMap``, route lane ids and centerline.

Polygons are stored in NAVSIM's order (``PDMDrivableMap.from_simulation``): ROADBLOCK polygons, then
the interior lanes of every roadblock (LANE) and the interior lane connectors of every roadblock
connector (LANE_CONNECTOR; the connector polygon itself is not stored), then INTERSECTION and
CARPARK_AREA polygons. Only objects whose polygon intersects the axis-aligned square of half-size
``map_radius_m`` around the ego centre at t = 0 are kept (nuplan ``get_proximal_map_objects``).
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely

from navsafe.errors import NavsafeError
from navsafe.pdms.point_in_polygon import MembershipGrid, PolygonGrid, contains_masks
from navsafe.pdms.states import MapLayer

#: Point count from which single-polygon queries build and use a cell grid.
GRID_MIN_POINTS = 20_000
#: Point count from which membership queries build and use the shared bit-mask grid (building it
#: costs ~30 ms for a 200 m patch; GEOS on the bounding-box candidates costs ~0.6 us a point, so the
#: grid pays from ~50,000 points: vocabulary scoring, not one token's 15 PDM-Closed proposals) ...
GRID_MIN_MEMBERSHIP_POINTS = 40_000
#: ... and the point x polygon count from which they use it once it exists.
GRID_REUSE_POINT_POLYGON_TESTS = 5_000
#: The membership grid is laid over the queried points (and the hint of
#: :meth:`MapContext.expect_membership_queries`) plus this margin [m], not over the whole patch; a later
#: query with more than :data:`GRID_REBUILD_OUTSIDE_SHARE` of its points off the grid lays a larger one.
GRID_REGION_MARGIN_M = 10.0
GRID_REBUILD_OUTSIDE_SHARE = 0.02
#: Grids are shared between map contexts with the same polygons (the tokens of one log carry the same
#: map patch, and their egos are a few metres apart): from the second context with the same polygons
#: on, a grid built for a hinted region is laid this much wider [m] on every side, and the next context
#: with those polygons whose region lies on it uses it instead of building its own (the first gets a
#: tight grid: tokens sampled across logs rarely meet their polygons again). Answers are exact on any
#: grid, so results do not change.
GRID_SHARE_MARGIN_M = 25.0
#: At most this many shared grids are kept per process (least recently used first out).
GRID_SHARED_MAX = 2
_SHARED_GRIDS: OrderedDict[bytes, MembershipGrid] = OrderedDict()

#: Layers whose polygons are drivable area for NON_DRIVABLE_AREA (pdm_scorer._calculate_ego_area).
DRIVABLE_LAYERS = (MapLayer.ROADBLOCK, MapLayer.INTERSECTION, MapLayer.DRIVABLE_AREA, MapLayer.CARPARK_AREA)
#: Layers of lane polygons for MULTIPLE_LANES and ONCOMING_TRAFFIC.
LANE_LAYERS = (MapLayer.LANE, MapLayer.LANE_CONNECTOR)


def _object_array(items: Sequence[object]) -> np.ndarray:
    out = np.empty(len(items), dtype=object)
    out[:] = list(items)
    return out


def _as_polygon(ring_or_polygon, what: str) -> shapely.Polygon:
    if isinstance(ring_or_polygon, shapely.Polygon):
        return ring_or_polygon
    ring = np.asarray(ring_or_polygon, dtype=np.float64)
    if ring.ndim != 2 or ring.shape[1] != 2 or len(ring) < 3:
        raise NavsafeError(f"{what}: a polygon needs an (V >= 3, 2) coordinate array, got shape {ring.shape}")
    return shapely.Polygon(ring)


@dataclass(frozen=True, eq=False)
class MapContext:
    """Drivable-map polygons with ids and types, on-route lane ids and the route centerline.

    Attributes:
        polygon_ids: ``(P,)`` map-object ids, NAVSIM order.
        polygon_types: ``(P,)`` :class:`MapLayer` of each polygon.
        polygons: ``(P,)`` object array of shapely polygons, global frame.
        route_lane_ids: ids of on-route lanes and lane connectors.
        centerline: ``(M, 3)`` route centerline (x, y, heading), global frame; progress is measured
            along its (x, y) polyline.
    """

    polygon_ids: tuple[str, ...]
    polygon_types: tuple[MapLayer, ...]
    polygons: np.ndarray
    route_lane_ids: frozenset[str]
    centerline: np.ndarray

    def __post_init__(self) -> None:
        polys = self.polygons if isinstance(self.polygons, np.ndarray) else _object_array(list(self.polygons))
        object.__setattr__(self, "polygons", polys)
        object.__setattr__(self, "polygon_ids", tuple(str(i) for i in self.polygon_ids))
        object.__setattr__(self, "polygon_types", tuple(MapLayer(t) for t in self.polygon_types))
        object.__setattr__(self, "route_lane_ids", frozenset(str(i) for i in self.route_lane_ids))
        if not (len(self.polygon_ids) == len(self.polygon_types) == len(polys)):
            raise NavsafeError(
                f"polygon_ids / polygon_types / polygons have unequal lengths "
                f"({len(self.polygon_ids)}/{len(self.polygon_types)}/{len(polys)})"
            )
        if polys.ndim != 1:
            raise NavsafeError(f"polygons: expected a 1-D sequence of shapely Polygons, got shape {polys.shape}")
        for pid, ptype, p in zip(self.polygon_ids, self.polygon_types, polys):
            if not isinstance(p, shapely.Polygon):
                what = getattr(p, "geom_type", type(p).__name__)
                parts = f" of {len(p.geoms)} parts" if hasattr(p, "geoms") else ""
                raise NavsafeError(f"polygons: {ptype.name.lower()} {pid} is a {what}{parts}, not a Polygon "
                                   "(the scorer needs one polygon per map object)")
        line = np.asarray(self.centerline, dtype=np.float64)
        if line.ndim != 2 or line.shape[1] not in (2, 3) or len(line) < 2:
            raise NavsafeError(f"centerline: expected an (M >= 2, 3) array, got shape {line.shape}")
        object.__setattr__(self, "centerline", line)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_layers(
        cls,
        roadblocks: Sequence[tuple[str, object, Sequence[tuple[str, object]]]] = (),
        roadblock_connectors: Sequence[tuple[str, object, Sequence[tuple[str, object]]]] = (),
        intersections: Sequence[tuple[str, object]] = (),
        carparks: Sequence[tuple[str, object]] = (),
        route_lane_ids: Iterable[str] = (),
        centerline: np.ndarray | None = None,
        patch_center_xy: Sequence[float] | None = None,
        map_radius_m: float = 100.0,
    ) -> MapContext:
        """Assemble the drivable map in NAVSIM's order.

        ``roadblocks`` / ``roadblock_connectors``: ``(id, polygon, [(lane_id, lane_polygon), ...])``;
        ``intersections`` / ``carparks``: ``(id, polygon)``. Polygons are shapely polygons or ``(V, 2)``
        rings. With ``patch_center_xy`` (the ego centre at t = 0), objects whose polygon does not
        intersect the square of half-size ``map_radius_m`` around it are dropped, as NAVSIM does.
        """
        patch = None
        if patch_center_xy is not None:
            cx, cy = float(patch_center_xy[0]), float(patch_center_xy[1])
            patch = shapely.box(cx - map_radius_m, cy - map_radius_m, cx + map_radius_m, cy + map_radius_m)

        def keep(poly: shapely.Polygon) -> bool:
            return patch is None or bool(poly.intersects(patch))

        ids: list[str] = []
        types: list[MapLayer] = []
        polys: list[shapely.Polygon] = []
        kept_blocks = []
        for rid, rpoly, lanes in roadblocks:
            rp = _as_polygon(rpoly, f"roadblock {rid}")
            if keep(rp):
                kept_blocks.append((MapLayer.LANE, lanes))
                ids.append(str(rid))
                types.append(MapLayer.ROADBLOCK)
                polys.append(rp)
        for cid, cpoly, connectors in roadblock_connectors:
            if keep(_as_polygon(cpoly, f"roadblock connector {cid}")):
                kept_blocks.append((MapLayer.LANE_CONNECTOR, connectors))
        for layer, lanes in kept_blocks:
            for lid, lpoly in lanes:
                ids.append(str(lid))
                types.append(layer)
                polys.append(_as_polygon(lpoly, f"lane {lid}"))
        for layer, objects in ((MapLayer.INTERSECTION, intersections), (MapLayer.CARPARK_AREA, carparks)):
            for oid, opoly in objects:
                op = _as_polygon(opoly, f"{layer.name.lower()} {oid}")
                if keep(op):
                    ids.append(str(oid))
                    types.append(layer)
                    polys.append(op)
        if centerline is None:
            raise NavsafeError("centerline: required")
        return cls(tuple(ids), tuple(types), _object_array(polys),
                   frozenset(route_lane_ids), np.asarray(centerline, dtype=np.float64))

    # ------------------------------------------------------------------ derived, cached
    def indices_of(self, layers: Iterable[MapLayer]) -> np.ndarray:
        """Indices of the polygons of the given layers (``get_indices_of_map_type``)."""
        wanted = set(layers)
        return np.array([i for i, t in enumerate(self.polygon_types) if t in wanted], dtype=np.intp)

    @cached_property
    def drivable_indices(self) -> np.ndarray:
        return self.indices_of(DRIVABLE_LAYERS)

    @cached_property
    def lane_indices(self) -> np.ndarray:
        return self.indices_of(LANE_LAYERS)

    @cached_property
    def on_route_lane_indices(self) -> np.ndarray:
        return np.array([i for i in self.lane_indices if self.polygon_ids[i] in self.route_lane_ids], dtype=np.intp)

    @cached_property
    def intersection_indices(self) -> np.ndarray:
        return self.indices_of([MapLayer.INTERSECTION])

    @cached_property
    def prepared_polygons(self) -> np.ndarray:
        """The polygons, GEOS-prepared (point-in-polygon runs on these)."""
        polys = _object_array([shapely.Polygon(p) for p in self.polygons])
        shapely.prepare(polys)
        return polys

    @cached_property
    def centerline_linestring(self) -> shapely.LineString:
        """NAVSIM's ``PDMPath.linestring`` (x, y of the discrete path)."""
        return shapely.linestrings(self.centerline[:, :2])

    def contains_xy(self, polygon_index: int, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``shapely.vectorized.contains`` semantics: strict interior, boundary points are outside.

        Large queries go through a cached :class:`~navsafe.pdms.point_in_polygon.PolygonGrid`, which
        returns the same answers as GEOS for every point.
        """
        if np.size(x) >= GRID_MIN_POINTS:
            grids = self._grids
            if polygon_index not in grids:
                grids[polygon_index] = PolygonGrid(self.polygons[polygon_index])
            return grids[polygon_index].contains_xy(x, y)
        return shapely.contains_xy(self.prepared_polygons[polygon_index], x, y)

    @cached_property
    def _grids(self) -> dict[int, PolygonGrid]:
        return {}

    def layer_bits(self, indices: np.ndarray) -> np.ndarray:
        """``(W,) uint64`` mask with the bits of the given polygon indices (see :meth:`membership`)."""
        words = max(1, -(-len(self.polygons) // 64))
        out = np.zeros(words, dtype=np.uint64)
        for i in np.asarray(indices, dtype=np.intp):
            out[i // 64] |= np.uint64(1) << np.uint64(i % 64)
        return out

    def membership(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``(K, W) uint64``: bit ``i % 64`` of word ``i // 64`` is set iff polygon i contains the point.

        ``contains_xy`` semantics (boundary points are outside). Large queries go through a cached
        :class:`~navsafe.pdms.point_in_polygon.MembershipGrid`; answers are the same either way.
        """
        x = np.asarray(x, dtype=np.float64).ravel()
        y = np.asarray(y, dtype=np.float64).ravel()
        tests = len(x) * len(self.polygons)
        built = self.__dict__.get("_membership_grid") is not None
        if len(x) >= GRID_MIN_MEMBERSHIP_POINTS or (built and tests >= GRID_REUSE_POINT_POLYGON_TESTS):
            return self._membership_grid_for(x, y).masks(x, y)
        return contains_masks(list(self.prepared_polygons), x, y)

    def expect_membership_queries(self, xmin: float, ymin: float, xmax: float, ymax: float) -> None:
        """Say where the coming large :meth:`membership` queries lie (global frame, before the margin),
        so that the grid, when first built, covers all of them at once (e.g. every proposal of a
        vocabulary scored in batches)."""
        self.__dict__["_membership_hint"] = (float(xmin), float(ymin), float(xmax), float(ymax))

    def _membership_grid_for(self, x: np.ndarray, y: np.ndarray) -> MembershipGrid:
        """The kept grid if it answers (nearly) all these points, else a new one over them, the hint
        and the old grid's region."""
        grid = self.__dict__.get("_membership_grid")
        if grid is not None and (grid.full or (len(x) and grid.covers_box(x.min(), y.min(), x.max(), y.max()))):
            return grid  # (a NaN bound fails the box test and takes the counting path)
        finite = np.isfinite(x) & np.isfinite(y)
        if grid is not None:
            outside = np.count_nonzero(~grid.covers(x, y) & finite)
            if outside <= GRID_REBUILD_OUTSIDE_SHARE * len(x):
                return grid
        boxes = []
        if finite.any():
            xs, ys = x[finite], y[finite]
            boxes.append((xs.min(), ys.min(), xs.max(), ys.max()))
        if "_membership_hint" in self.__dict__:
            boxes.append(self.__dict__["_membership_hint"])
        margin = GRID_REGION_MARGIN_M
        region = None
        if boxes:
            b = np.array(boxes)
            region = (b[:, 0].min() - margin, b[:, 1].min() - margin, b[:, 2].max() + margin, b[:, 3].max() + margin)
            if grid is not None and not grid.full:
                r = grid.region
                region = (min(region[0], r[0]), min(region[1], r[1]), max(region[2], r[2]), max(region[3], r[3]))
        key = self._content_key
        if grid is None and region is not None:
            shared = _SHARED_GRIDS.get(key)
            if shared is not None and shared.answers_box(*region):
                _SHARED_GRIDS.move_to_end(key)
                self.__dict__["_membership_grid"] = shared
                return shared
        if region is not None and "_membership_hint" in self.__dict__ and key in _SHARED_GRIDS:
            # a second context with these polygons (the next token of a log): more may follow, so the
            # grid is laid wider for them; a first one (tokens sampled across logs) gets the tight grid
            wide = GRID_SHARE_MARGIN_M
            region = (region[0] - wide, region[1] - wide, region[2] + wide, region[3] + wide)
        grid = MembershipGrid(list(self.prepared_polygons), region=region)
        self.__dict__["_membership_grid"] = grid
        _SHARED_GRIDS[key] = grid
        _SHARED_GRIDS.move_to_end(key)
        while len(_SHARED_GRIDS) > GRID_SHARED_MAX:
            _SHARED_GRIDS.popitem(last=False)
        return grid

    @cached_property
    def _content_key(self) -> bytes:
        """Digest of the polygons (WKB, in order): contexts with equal keys can share a grid."""
        digest = hashlib.blake2b(digest_size=20)
        digest.update(len(self.polygons).to_bytes(8, "little"))
        for wkb in shapely.to_wkb(np.asarray(self.polygons, dtype=object)):
            digest.update(len(wkb).to_bytes(8, "little"))
            digest.update(wkb)
        return digest.digest()

    @property
    def membership_grid(self) -> MembershipGrid | None:
        """The bit-mask grid the large queries use (None before the first one)."""
        return self.__dict__.get("_membership_grid")

    def in_layer(self, x: np.ndarray, y: np.ndarray, layers: Iterable[MapLayer]) -> np.ndarray:
        """Point strictly inside any polygon of the layers (``PDMDrivableMap.is_in_layer``, 'within')."""
        out = np.zeros(np.shape(x), dtype=bool)
        for i in self.indices_of(layers):
            out |= self.contains_xy(int(i), x, y)
        return out
