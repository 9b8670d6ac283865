"""Route, starting lane and centerline of PDM-Closed (NAVSIM v1.1, spec §3.1 steps 1, 4, 5).

Reimplements, on :class:`navsafe.data.map_api.NuPlanMap`:

* ``utils/route_utils.py``: the route roadblock correction (starting roadblock, backward / forward
  breadth-first search, gap filling between unlinked roadblocks, loop cutting);
* ``abstract_pdm_planner.py``: the route dictionaries (deduplicated roadblock ids resolved as ROADBLOCK,
  else ROADBLOCK_CONNECTOR; their interior lanes), the starting lane and the Dijkstra centerline
  (``utils/graph_search/dijkstra.py``, ``bfs_roadblock.py``);
* ``utils/pdm_path.py``: :class:`PDMPath` (unwrapped headings, cumulative arc length, scipy-``interp1d``
  interpolation clipped to ``[1e-5, length]``, the "fast" substring) and the parallel offset paths.

Frames and units: every pose is global (the map's projected CRS, metres), headings in rad. Graph
searches keep NAVSIM's tie-breaking (first minimum, queue order) because the chosen route decides
the centerline and with it every progress number.
"""

from __future__ import annotations

import weakref
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import shapely

from navsafe.data.map_api import Lane, LaneConnector, MapLayer, NuPlanMap, Roadblock
from navsafe.errors import NavsafeError

#: route_utils.get_current_roadblock_candidates defaults
START_HEADING_ERROR_RAD = np.pi / 4
START_DISPLACEMENT_ERROR_M = 3.0
START_QUERY_RADIUS_M = 1.0
#: route_utils.route_roadblock_correction defaults
BACKWARD_SEARCH_DEPTH = 15
FORWARD_SEARCH_DEPTH = 30
#: abstract_pdm_planner._get_discrete_centerline default
CENTERLINE_SEARCH_DEPTH = 30
#: route_utils.remove_route_loops: overlap area that marks a loop
LOOP_OVERLAP_AREA_M2 = 1.0

LaneEdge = Lane | LaneConnector


def interior_edge(map_api: NuPlanMap, block: Roadblock, edge_id: str) -> LaneEdge:
    """An interior edge of ``block``: a lane of a ROADBLOCK or a lane connector of a ROADBLOCK_CONNECTOR
    (looked up by layer, as nuplan's ``interior_edges``: fids may repeat across GeoPackage tables)."""
    return map_api.lane(edge_id) if block.layer == MapLayer.ROADBLOCK else map_api.lane_connector(edge_id)


def next_edge(map_api: NuPlanMap, edge: LaneEdge, edge_id: str) -> LaneEdge:
    """A successor of ``edge``: lanes continue into lane connectors and connectors into lanes."""
    return map_api.lane_connector(edge_id) if edge.layer == MapLayer.LANE else map_api.lane(edge_id)


class RouteError(NavsafeError):
    """A route that PDM-Closed cannot use (empty, or ids missing from the map); the message says which."""


def normalize_angle(angle_rad: np.ndarray | float) -> np.ndarray:
    """NAVSIM's ``normalize_angle``: ``atan2(sin, cos)``, range ``[-pi, pi]``."""
    return np.arctan2(np.sin(angle_rad), np.cos(angle_rad))


# --------------------------------------------------------------------------------------------- blocks
def resolve_block(map_api: NuPlanMap, block_id: str) -> Roadblock | None:
    """The ROADBLOCK ``block_id``, else the ROADBLOCK_CONNECTOR, else None (nuplan ``get_map_object``)."""
    for getter in (map_api.roadblock, map_api.roadblock_connector):
        try:
            return getter(str(block_id))
        except KeyError:
            continue
    return None


def _neighbours(map_api: NuPlanMap, block: Roadblock, ids: Sequence[str]) -> list[Roadblock]:
    """Graph neighbours of a block: a roadblock's are roadblock connectors and a connector's are
    roadblocks (nuplan builds them by layer, so an id shared by both layers resolves correctly)."""
    getter = map_api.roadblock_connector if block.layer == MapLayer.ROADBLOCK else map_api.roadblock
    out = []
    for i in ids:
        try:
            out.append(getter(i))
        except KeyError:
            continue
    return out


def _incoming(map_api: NuPlanMap, block: Roadblock) -> list[Roadblock]:
    return _neighbours(map_api, block, block.incoming_ids)


def _outgoing(map_api: NuPlanMap, block: Roadblock) -> list[Roadblock]:
    return _neighbours(map_api, block, block.outgoing_ids)


@dataclass(frozen=True)
class RouteDicts:
    """NAVSIM's ``_route_roadblock_dict`` / ``_route_lane_dict`` (insertion order kept).

    Attributes:
        roadblock_ids: deduplicated route roadblock (connector) ids, route order.
        blocks: the resolved blocks, same order.
        lane_ids: interior lane / lane-connector ids of the blocks, route then file order.
        lanes: the lane objects of ``lane_ids``, same order.
    """

    roadblock_ids: tuple[str, ...]
    blocks: tuple[Roadblock, ...]
    lane_ids: tuple[str, ...]
    lanes: tuple[LaneEdge, ...] = ()

    def edge(self, lane_id: str) -> LaneEdge:
        """The on-route lane (connector) ``lane_id``."""
        return self.lanes[self.lane_ids.index(lane_id)]


#: per map, the last routes loaded (ids -> RouteDicts): a metric cache loads the logged route twice
#: (PDM-Closed, NAVSIM v2's red lights) and the frames of a log mostly share their routes
_ROUTE_MEMO: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
ROUTE_MEMO_SIZE = 256


def load_route(map_api: NuPlanMap, roadblock_ids: Iterable[str]) -> RouteDicts:
    """``_load_route_dicts``: dedupe (first kept), resolve each id, collect interior lanes.

    A pure function of the map and the ids (the map's objects never change), so the last
    :data:`ROUTE_MEMO_SIZE` routes of each map are remembered.

    Raises:
        RouteError: an id is neither a ROADBLOCK nor a ROADBLOCK_CONNECTOR (NAVSIM crashes there).
    """
    key = tuple(str(r) for r in roadblock_ids)
    try:
        memo = _ROUTE_MEMO.setdefault(map_api, {})
    except TypeError:  # a map stand-in without weak references: nothing remembered
        return _load_route(map_api, key)
    route = memo.get(key)
    if route is None:
        route = _load_route(map_api, key)
        if len(memo) >= ROUTE_MEMO_SIZE:
            memo.pop(next(iter(memo)))
        memo[key] = route
    return route


def _load_route(map_api: NuPlanMap, roadblock_ids: tuple[str, ...]) -> RouteDicts:
    ids: list[str] = []
    blocks: list[Roadblock] = []
    lanes: dict[str, LaneEdge] = {}
    for block_id in dict.fromkeys(str(r) for r in roadblock_ids):
        block = resolve_block(map_api, block_id)
        if block is None:
            raise RouteError(
                f"route roadblock '{block_id}' is neither a ROADBLOCK nor a ROADBLOCK_CONNECTOR "
                f"of map {map_api.location}"
            )
        if block.id in ids:  # dict semantics: a re-inserted key keeps its first position
            continue
        ids.append(block.id)
        blocks.append(block)
        for lane_id in block.interior_ids:
            lanes[lane_id] = interior_edge(map_api, block, lane_id)
    return RouteDicts(tuple(ids), tuple(blocks), tuple(lanes), tuple(lanes.values()))


# ------------------------------------------------------------------------------------- route fixes
def _nearest_baseline_point(path: np.ndarray, xy: np.ndarray) -> tuple[int, np.ndarray]:
    distances = ((path[:, :2] - xy[None]) ** 2.0).sum(axis=-1) ** 0.5
    return int(np.argmin(distances)), distances


def current_roadblock_candidates(
    rear_axle: np.ndarray, map_api: NuPlanMap, route_ids: Sequence[str]
) -> tuple[Roadblock, list[Roadblock]]:
    """``get_current_roadblock_candidates``: the most promising start block and the candidates.

    Candidates are the ROADBLOCK and ROADBLOCK_CONNECTOR objects whose geometry intersects the square
    of half-size 1 m around the rear axle, else the nearest object of each layer. A candidate
    qualifies through any interior lane whose nearest baseline point has heading error < pi/4 and
    distance < 3 m (a block is listed once per qualifying lane, as NAVSIM does).

    Args:
        rear_axle: ``(3,)`` global rear-axle pose (x, y, heading).
    Raises:
        RouteError: no roadblock at all in the map.
    """
    xy = np.asarray(rear_axle[:2], dtype=np.float64)
    heading = float(rear_axle[2])
    layers = (MapLayer.ROADBLOCK, MapLayer.ROADBLOCK_CONNECTOR)
    proximal = map_api.proximal_ids(xy, START_QUERY_RADIUS_M, layers)
    candidates = [map_api.roadblock(i) for i in proximal[MapLayer.ROADBLOCK]]
    candidates += [map_api.roadblock_connector(i) for i in proximal[MapLayer.ROADBLOCK_CONNECTOR]]
    if not candidates:
        for layer in layers:
            nearest_id, _ = map_api.nearest(xy, layer)
            if nearest_id is not None:
                block = (map_api.roadblock if layer == MapLayer.ROADBLOCK else map_api.roadblock_connector)(
                    nearest_id
                )
                candidates.append(block)
    if not candidates:
        raise RouteError(f"no ROADBLOCK or ROADBLOCK_CONNECTOR in map {map_api.location}")

    route = set(route_ids)
    on_route, on_route_err, others, others_err = [], [], [], []
    block_displacement = []
    for block in candidates:
        best_displacement = np.inf
        for lane_id in block.interior_ids:
            path = interior_edge(map_api, block, lane_id).baseline_path
            argmin, distances = _nearest_baseline_point(path, xy)
            heading_error = float(np.abs(normalize_angle(path[argmin, 2] - heading)))
            displacement = float(distances[argmin])
            best_displacement = min(best_displacement, displacement)
            if heading_error < START_HEADING_ERROR_RAD and displacement < START_DISPLACEMENT_ERROR_M:
                if block.id in route:
                    on_route.append(block)
                    on_route_err.append(displacement)
                else:
                    others.append(block)
                    others_err.append(displacement)
        block_displacement.append(best_displacement)
    if on_route:
        return on_route[int(np.argmin(on_route_err))], on_route
    if others:
        return others[int(np.argmin(others_err))], others
    return candidates[int(np.argmin(block_displacement))], candidates


def bfs_roadblocks(
    map_api: NuPlanMap, start_id: str, target_ids: Sequence[str] | str, max_depth: int, forward: bool = True
) -> tuple[list[Roadblock], list[str], bool]:
    """``BreadthFirstSearchRoadBlock.search``: level-by-level search without a visited set.

    Parents are keyed by ``(id, depth)`` (a later parent at the same depth overwrites an earlier one);
    the goal test runs when a block is taken from the queue, the start block included. A backward
    search returns the path target -> ... -> start, a forward one start -> ... -> target.

    Returns:
        ``(blocks, ids, found)``; when not found the path ends at the last block put in the queue.
    """
    targets = [target_ids] if isinstance(target_ids, str) else list(target_ids)
    start = resolve_block(map_api, start_id)
    if start is None:
        raise RouteError(f"route roadblock '{start_id}' is not in map {map_api.location}")
    queue: deque[Roadblock | None] = deque([start, None])
    parent: dict[tuple[str, int], Roadblock | None] = {(start.id, 1): None}
    end_edge, end_depth, depth, found = start, 1, 1, False
    while queue:
        current = queue.popleft()
        if depth > max_depth:
            break
        if current is None:
            depth += 1
            queue.append(None)
            if queue[0] is None:
                break
            continue
        if current.id in targets and depth <= max_depth:
            end_edge, end_depth, found = current, depth, True
            break
        for nxt in (_outgoing if forward else _incoming)(map_api, current):
            queue.append(nxt)
            parent[(nxt.id, depth + 1)] = current
            end_edge, end_depth = nxt, depth + 1
    path = [end_edge]
    d = end_depth
    while parent.get((path[-1].id, d)) is not None:
        path.append(parent[(path[-1].id, d)])
        d -= 1
    if forward:
        path.reverse()
    return path, [b.id for b in path], found


def remove_route_loops(blocks: list[Roadblock], ids: list[str]) -> tuple[list[Roadblock], list[str]]:
    """``remove_route_loops``: cut the route at the first roadblock connector that overlaps an earlier
    connector by more than 1 m^2 (bounding boxes first, as NAVSIM's STRtree query)."""
    seen: list[shapely.Polygon] = []
    loop_idx = None
    for idx, block in enumerate(blocks):
        if block.layer != MapLayer.ROADBLOCK_CONNECTOR:
            continue
        if not seen:
            seen.append(block.polygon)
            continue
        tree = shapely.STRtree(seen)
        for j in tree.query(block.polygon):
            if seen[int(j)].intersection(block.polygon).area > LOOP_OVERLAP_AREA_M2:
                loop_idx = idx
                break
        if loop_idx:
            break
        seen.append(block.polygon)
    if loop_idx:
        return blocks[:loop_idx], ids[:loop_idx]
    return blocks, ids


def correct_route(rear_axle: np.ndarray, map_api: NuPlanMap, route: RouteDicts) -> list[str]:
    """``route_roadblock_correction``: the corrected route roadblock ids (may repeat; dedupe on load).

    Raises:
        RouteError: empty route with an off-route start (NAVSIM raises IndexError there).
    """
    start_block, start_candidates = current_roadblock_candidates(rear_axle, map_api, route.roadblock_ids)
    candidate_ids = [b.id for b in start_candidates]
    blocks = list(route.blocks)
    ids = list(route.roadblock_ids)

    # Fix 1: the ego starts off-route
    if start_block.id not in ids:
        if not ids:
            raise RouteError("empty route: no roadblock ids at the current frame")
        path, path_ids, found = bfs_roadblocks(
            map_api, ids[0], candidate_ids, BACKWARD_SEARCH_DEPTH, forward=False
        )
        if found:
            blocks[:0] = path[:-1]
            ids[:0] = path_ids[:-1]
        else:
            path, path_ids, found = bfs_roadblocks(map_api, start_block.id, ids[:3], FORWARD_SEARCH_DEPTH)
            if found:
                end_idx = int(np.argmax(np.array(ids) == path_ids[-1]))
                blocks = blocks[end_idx + 1 :]
                ids = ids[end_idx + 1 :]
                blocks[:0] = path
                ids[:0] = path_ids

    # Fix 2: fill gaps between consecutive blocks that are not linked
    to_insert: dict[int, tuple[list[Roadblock], list[str]]] = {}
    for i in range(len(blocks) - 1):
        if ids[i] in blocks[i + 1].incoming_ids:
            continue
        path, path_ids, found = bfs_roadblocks(map_api, ids[i], ids[i + 1], FORWARD_SEARCH_DEPTH)
        if found and path and len(path) >= 3:
            to_insert[i] = (path[1:-1], path_ids[1:-1])
    offset = 1
    for i, (path, path_ids) in to_insert.items():
        blocks[i + offset : i + offset] = path
        ids[i + offset : i + offset] = path_ids
        offset += len(path)

    # Fix 3: cut loops
    blocks, ids = remove_route_loops(blocks, ids)
    return ids


# ---------------------------------------------------------------------------------------- PDMPath
def _interp1d_rows(x: np.ndarray, y: np.ndarray, x_new: np.ndarray) -> np.ndarray:
    """scipy ``interp1d(x, y, axis=0)`` (kind linear, ``_call_linear``) at ``x_new``; ``x`` sorted."""
    idx = np.minimum(np.maximum(np.searchsorted(x, x_new), 1), len(x) - 1)
    lo, hi = idx - 1, idx
    slope = (y[hi] - y[lo]) / (x[hi] - x[lo])[:, None]
    return slope * (x_new - x[lo])[:, None] + y[lo]


class PDMPath:
    """NAVSIM's ``PDMPath`` over a discrete ``(M, 3)`` path (x, y, heading), global frame.

    The heading is ``np.unwrap``-ed, progress is the cumulative vertex distance (duplicated vertices
    where lanes meet give zero-length steps, as in NAVSIM), and :meth:`interpolate` is scipy's linear
    ``interp1d`` over progress (stable-sorted, left bracket) with distances clipped to
    ``[1e-5, length]`` and the heading re-normalised.
    """

    def __init__(self, discrete_path: np.ndarray) -> None:
        path = np.array(discrete_path, dtype=np.float64)
        if path.ndim != 2 or path.shape[1] != 3 or len(path) < 2:
            raise NavsafeError(f"discrete_path: expected an (M >= 2, 3) array, got shape {path.shape}")
        self.discrete_path = path.copy()
        self.discrete_path.setflags(write=False)
        states = path.copy()
        states[:, 2] = np.unwrap(states[:, 2], axis=0)
        step = np.linalg.norm(np.diff(states[:, :2], axis=0), axis=1)
        self.progress = np.cumsum(np.append(0.0, step), dtype=np.float64)
        order = np.argsort(self.progress, kind="mergesort")  # interp1d(assume_sorted=False)
        self._x = self.progress[order]
        self._y = states[order]
        self.states = states
        self.linestring = shapely.linestrings(states[:, :2])
        for arr in (self.progress, self.states):
            arr.setflags(write=False)

    @property
    def length(self) -> float:
        """``progress[-1]`` [m]."""
        return float(self.progress[-1])

    def project(self, points_xy: np.ndarray) -> np.ndarray:
        """Arc length of the closest point (shapely ``line_locate_point``) for ``(..., 2)`` points."""
        pts = shapely.points(np.asarray(points_xy, dtype=np.float64))
        return shapely.line_locate_point(self.linestring, pts)

    def interpolate(self, distances_m: np.ndarray | Sequence[float]) -> np.ndarray:
        """``(K, 3)`` poses (x, y, heading in [-pi, pi]) at arc lengths ``distances_m (K,)``."""
        d = np.minimum(np.maximum(np.asarray(distances_m, dtype=np.float64).reshape(-1), 1e-5), self.length)
        out = _interp1d_rows(self._x, self._y, d)
        out[..., 2] = normalize_angle(out[..., 2])
        out[np.isnan(out)] = 0.0
        return out

    def substring(self, start_m: float, end_m: float) -> shapely.LineString:
        """NAVSIM's ``substring``: the vertices whose progress lies in ``[start, end]`` (ends not cut)
        when there are at least two, else shapely's ``substring``."""
        start = float(np.clip(start_m, 0.0, self.length))
        end = float(np.clip(end_m, 0.0, self.length))
        inside = (start <= self.progress) & (self.progress <= end)
        coords = self.states[inside, :2]
        if len(coords) > 1:
            return shapely.LineString(coords)
        from shapely.ops import substring

        return substring(self.linestring, start, end)


def parallel_path(discrete_path: np.ndarray, offset_m: float) -> np.ndarray:
    """``parallel_discrete_path``: every vertex shifted by ``offset_m`` along heading + pi/2 (left > 0)."""
    path = np.asarray(discrete_path, dtype=np.float64)
    theta = path[:, 2] + np.pi / 2
    return np.column_stack(
        [path[:, 0] + np.cos(theta) * offset_m, path[:, 1] + np.sin(theta) * offset_m, path[:, 2]]
    )


# ------------------------------------------------------------------------------- lanes, centerline
def baseline_length_m(edge: LaneEdge) -> float:
    """nuplan ``baseline_path.length`` (the shapely LineString length)."""
    return float(shapely.length(shapely.linestrings(edge.baseline_path[:, :2])))


def starting_lane(
    map_api: NuPlanMap,
    route: RouteDicts,
    rear_axle: np.ndarray,
    footprint: shapely.Polygon,
    center_xy: np.ndarray,
    intersecting_ids: Sequence[str],
) -> LaneEdge:
    """``_get_starting_lane``.

    1. On-route lanes among ``intersecting_ids`` (drivable-map polygons touching the rear-axle point):
       the one with the smallest heading error at its nearest baseline vertex.
    2. Else the first on-route lane whose polygon contains the ego centre, else (as NAVSIM's loop
       leaves it) the lane closest to the ego footprint seen before that.
    """
    xy = np.asarray(rear_axle[:2], dtype=np.float64)
    route_lanes = set(route.lane_ids)
    lanes, errors = [], []
    for lane_id in intersecting_ids:
        if lane_id in route_lanes:
            lane = route.edge(lane_id)
            argmin, _ = _nearest_baseline_point(lane.baseline_path, xy)
            errors.append(float(np.abs(normalize_angle(lane.baseline_path[argmin, 2] - float(rear_axle[2])))))
            lanes.append(lane)
    if lanes:
        return lanes[int(np.argmin(np.abs(errors)))]
    chosen, closest = None, np.inf
    center = shapely.Point(float(center_xy[0]), float(center_xy[1]))
    for lane in route.lanes:
        if lane.polygon is not None and lane.polygon.contains(center):
            chosen = lane
            break
        distance = lane.polygon.distance(footprint) if lane.polygon is not None else np.inf
        if distance < closest:
            chosen, closest = lane, distance
    if chosen is None:
        raise RouteError("no on-route lane to start from")
    return chosen


def dijkstra_lanes(
    map_api: NuPlanMap, start: LaneEdge, candidate_ids: Sequence[str], target_block_id: str
) -> tuple[list[LaneEdge], bool]:
    """NAVSIM's lane-level ``Dijkstra.search`` (edge cost = baseline length, start cost 1).

    Only lanes in ``candidate_ids`` are expanded; the goal is any lane of ``target_block_id``. If it
    is not reached, the path ends at the deepest expanded lane (cheapest among the deepest).
    """
    candidates = set(candidate_ids)
    queue: list[LaneEdge] = [start]
    frontier: list[str] = [start.id]
    dist: list[float] = [1.0]
    depth: list[int] = [1]
    parent: dict[str, LaneEdge | None] = {start.id: None}
    expanded: list[LaneEdge] = []
    expanded_ids: set[str] = set()
    expanded_dist: list[float] = []
    expanded_depth: list[int] = []
    end_edge, found = start, False
    while queue:
        d, idx = min((val, i) for i, val in enumerate(dist))
        current, current_depth = queue[idx], depth[idx]
        del dist[idx], queue[idx], frontier[idx], depth[idx]
        if current.roadblock_id == target_block_id:
            end_edge, found = current, True
            break
        expanded.append(current)
        expanded_ids.add(current.id)
        expanded_dist.append(d)
        expanded_depth.append(current_depth)
        for next_id in current.outgoing_ids:
            if next_id not in candidates:
                continue
            nxt = next_edge(map_api, current, next_id)
            alt = d + baseline_length_m(nxt)
            if next_id not in expanded_ids and next_id not in frontier:
                parent[next_id] = current
                queue.append(nxt)
                frontier.append(next_id)
                dist.append(alt)
                depth.append(current_depth + 1)
            elif next_id in frontier:
                k = frontier.index(next_id)
                if alt < dist[k]:
                    parent[next_id] = current
                    dist[k] = alt
                    depth[k] = current_depth + 1
    if not found:
        max_depth = max(expanded_depth)
        at_max = [i for i, v in enumerate(expanded_depth) if v == max_depth]
        _, j = min((expanded_dist[i], k) for k, i in enumerate(at_max))
        end_edge = expanded[at_max[j]]
    path = [end_edge]
    while parent[path[-1].id] is not None:
        path.append(parent[path[-1].id])
    path.reverse()
    return path, found


def discrete_centerline(
    map_api: NuPlanMap, route: RouteDicts, start: LaneEdge, search_depth: int = CENTERLINE_SEARCH_DEPTH
) -> tuple[np.ndarray, list[str]]:
    """``_get_discrete_centerline``: Dijkstra from the starting lane to the last roadblock of the
    window of ``search_depth`` route blocks from the current one; baseline paths concatenated.

    Returns:
        ``(M, 3)`` discrete centerline (x, y, heading), global frame, and the lane ids used.
    """
    ids = np.array(route.roadblock_ids)
    start_idx = int(np.argmax(ids == start.roadblock_id)) if len(ids) else 0
    window = route.roadblock_ids[start_idx : start_idx + search_depth]
    lanes, _ = dijkstra_lanes(map_api, start, route.lane_ids, window[-1])
    return np.concatenate([lane.baseline_path for lane in lanes], axis=0), [lane.id for lane in lanes]
