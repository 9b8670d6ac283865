"""PDM-Closed, NAVSIM v1.1's reference planner (spec §3.1), and its agent wrapper.

One call of :func:`run_pdm_closed` is what NAVSIM's ``MetricCacheProcessor`` does with its
``PDMClosedPlanner`` at iteration 0 of a scene:

1. correct the route (:func:`navsafe.pdms.route.correct_route`) and reload the route lanes;
2. query the drivable map: every ROADBLOCK, ROADBLOCK_CONNECTOR, INTERSECTION and CARPARK_AREA object
   intersecting the +-100 m square around the ego **centre**; stored as roadblocks, then the interior
   lanes of every roadblock and the lane connectors of every roadblock connector, then intersections
   and car parks (:func:`drivable_map`);
3. build PDM-Closed's own observation (:class:`ForecastObservation`): t = 0 objects within 100 m of
   the ego centre, capped at 50 vehicles / 25 pedestrians / 10 bicycles / 50 static objects (nearest
   first), agents extrapolated at constant velocity along their (possibly flipped) heading, one map
   per 0.2 s for 0..5 s, red on-route lane connectors as static ``red_light_<id>`` polygons, objects
   touching the ego at t = 0 (red lights: the ego within them) recorded as collided;
4. starting lane, Dijkstra centerline, the centerline and its +-1 m offsets as paths;
5. unroll 3 paths x 5 target speeds with IDM (:mod:`navsafe.pdms.idm`) for 40 steps of 0.1 s;
6. simulate the 15 proposals with the LQR tracker + bicycle (``navsafe.pdms.simulation``) and score
   them with the shared scorer against the forecast observation, EP normalised over all 15;
7. take the argmax (first on ties) and extend it with IDM to 50 steps (51 poses, 0..5 s).

Not reproduced: NAVSIM's planner object is reused by a worker, so its ``collided_track_ids`` grow
across scenes of the same worker and silently drop those tracks from later scenes; here every scene
starts with an empty list (deterministic, worker-independent). See ``docs/metric_cache.md``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely

from navsafe.agents.base import SensorlessAgent
from navsafe.data.map_api import MapLayer as NuPlanLayer
from navsafe.data.map_api import NuPlanMap
from navsafe.data.scene import DEFAULT_SAMPLING, AgentInput, Frame, Scene, Trajectory
from navsafe.errors import NavsafeError
from navsafe.geometry import global_to_ego
from navsafe.pdms.config import AGENT_TYPES, DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.footprint import box_corners
from navsafe.pdms.idm import RED_LIGHT_TOKEN, IDMConfig, ProposalGenerator, ego_footprint
from navsafe.pdms.map_context import MapContext
from navsafe.pdms.observation import Observation
from navsafe.pdms.route import (
    PDMPath,
    RouteError,
    correct_route,
    discrete_centerline,
    interior_edge,
    load_route,
    normalize_angle,
    parallel_path,
    starting_lane,
)
from navsafe.pdms.scorer import MetricArrays, score_states
from navsafe.pdms.simulation import simulate
from navsafe.pdms.states import MapLayer, State

#: pdm_object_manager.py MAX_DYNAMIC_OBJECTS / MAX_STATIC_OBJECTS
MAX_DYNAMIC_OBJECTS: dict[str, int] = {"vehicle": 50, "pedestrian": 25, "bicycle": 10}
MAX_STATIC_OBJECTS = 50


@dataclass(frozen=True)
class PDMClosedConfig:
    """``MetricCacheProcessor``'s PDM-Closed set-up (NAVSIM v1.1)."""

    trajectory_num_poses: int = 50  # future_sampling 50 x 0.1 s
    proposal_num_poses: int = 40  # proposal_sampling 40 x 0.1 s
    interval_s: float = 0.1
    map_radius_m: float = 100.0
    lateral_offsets_m: tuple[float, ...] = (-1.0, 1.0)
    # PDMObservation(observation_sample_res=2): one forecast map per 2 steps
    observation_sample_res: int = 2
    idm: IDMConfig = field(default_factory=IDMConfig)

    @property
    def observation_samples(self) -> int:
        """``PDMObservation._observation_samples``: max(proposal + 1 s, trajectory) steps."""
        extra = self.proposal_num_poses + int(1 / self.interval_s)
        return max(extra, self.trajectory_num_poses)


DEFAULT_PDM_CLOSED = PDMClosedConfig()


# ------------------------------------------------------------------------------------------ ego / tracks
def initial_ego_state(frame: Frame) -> np.ndarray:
    """``(len(State),)`` NAVSIM's initial EgoState as a state array: global rear-axle pose, logged body
    velocity and acceleration (float32 as NAVSIM holds them), zero steering and yaw rates."""
    st = frame.ego_status
    out = np.zeros(len(State), dtype=np.float64)
    out[State.X : State.HEADING + 1] = np.asarray(st.ego_pose, dtype=np.float64)
    out[State.VELOCITY_X : State.VELOCITY_Y + 1] = np.asarray(st.ego_velocity_mps, dtype=np.float64)
    out[State.ACCELERATION_X : State.ACCELERATION_Y + 1] = np.asarray(
        st.ego_acceleration_mps2, dtype=np.float64
    )
    return out


def ego_center_xy(rear_axle: np.ndarray, config: PDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
    """Box centre of the ego (rear axle + 1.461 m along the heading)."""
    d = config.rear_axle_to_center_m
    return np.array([rear_axle[0] + d * np.cos(rear_axle[2]), rear_axle[1] + d * np.sin(rear_axle[2])])


@dataclass(frozen=True, eq=False)
class TrackBoxes:
    """The annotated objects of one frame in the global frame (``annotations_to_detection_tracks``).

    Attributes:
        tokens, types: ``(n,)`` track tokens and lower-case type names.
        centers_xy: ``(n, 2)``; headings_rad ``(n,)`` wrapped with ``atan2``; lengths_m, widths_m,
            heights_m ``(n,)``; velocities_mps ``(n, 2)`` the box velocity rotated by the ego heading
            (zero for static types).
    """

    tokens: tuple[str, ...]
    types: tuple[str, ...]
    centers_xy: np.ndarray
    headings_rad: np.ndarray
    lengths_m: np.ndarray
    widths_m: np.ndarray
    heights_m: np.ndarray
    velocities_mps: np.ndarray

    @property
    def is_agent(self) -> np.ndarray:
        return np.array([t in AGENT_TYPES for t in self.types], dtype=bool)


def frame_tracks(frame: Frame) -> TrackBoxes:
    """Global boxes of a frame: ego rear axle + R(ego yaw) (x, y), heading wrap(yaw + ego yaw),
    agents' velocity R(ego yaw) (vx, vy) (NAVSIM treats the logged velocity as ego-frame)."""
    anns = frame.annotations
    ego = np.asarray(frame.ego_status.ego_pose, dtype=np.float64)
    if anns is None or len(anns) == 0:
        z = np.zeros(0)
        return TrackBoxes((), (), np.zeros((0, 2)), z, z, z, z, np.zeros((0, 2)))
    boxes = anns.boxes
    sin, cos = np.sin(ego[2]), np.cos(ego[2])
    x_rot = boxes[:, 0] * cos - boxes[:, 1] * sin
    y_rot = boxes[:, 0] * sin + boxes[:, 1] * cos
    heading = normalize_angle(normalize_angle(boxes[:, 6] + ego[2]))
    types = tuple(str(n).lower() for n in anns.names)
    agent = np.array([t in AGENT_TYPES for t in types], dtype=bool)
    vx, vy = anns.velocity_3d[:, 0], anns.velocity_3d[:, 1]
    vel = np.stack([vx * cos - vy * sin, vx * sin + vy * cos], axis=-1)
    vel[~agent] = 0.0
    return TrackBoxes(
        tuple(anns.track_tokens),
        types,
        np.stack([x_rot + ego[0], y_rot + ego[1]], axis=-1),
        heading,
        boxes[:, 3].copy(),
        boxes[:, 4].copy(),
        boxes[:, 5].copy(),
        vel,
    )


# ------------------------------------------------------------------------------------------ drivable map
_NUPLAN_TO_STATE_LAYER = {
    NuPlanLayer.ROADBLOCK: MapLayer.ROADBLOCK,
    NuPlanLayer.LANE: MapLayer.LANE,
    NuPlanLayer.LANE_CONNECTOR: MapLayer.LANE_CONNECTOR,
    NuPlanLayer.INTERSECTION: MapLayer.INTERSECTION,
    NuPlanLayer.CARPARK_AREA: MapLayer.CARPARK_AREA,
}


@dataclass(frozen=True, eq=False)
class DrivableMap:
    """NAVSIM's ``PDMDrivableMap`` content: ``ids (P,)``, ``types (P,)`` and ``polygons (P,)``."""

    ids: tuple[str, ...]
    types: tuple[MapLayer, ...]
    polygons: np.ndarray

    def ids_intersecting_point(self, xy: np.ndarray) -> list[str]:
        """Tokens of polygons that intersect the point (STRtree ``intersects``; boundary counts)."""
        hit = shapely.intersects(self.polygons, shapely.Point(float(xy[0]), float(xy[1])))
        return [self.ids[i] for i in np.flatnonzero(hit)]


def drivable_map(map_api: NuPlanMap, center_xy: np.ndarray, radius_m: float = 100.0) -> DrivableMap:
    """``PDMDrivableMap.from_simulation`` around the ego centre (see the module docstring for the order)."""
    layers = (
        NuPlanLayer.ROADBLOCK,
        NuPlanLayer.ROADBLOCK_CONNECTOR,
        NuPlanLayer.INTERSECTION,
        NuPlanLayer.CARPARK_AREA,
    )
    found = map_api.proximal_ids(np.asarray(center_xy, dtype=np.float64), radius_m, layers)
    ids: list[str] = []
    types: list[MapLayer] = []
    polys: list[object] = []
    for rid in found[NuPlanLayer.ROADBLOCK]:
        ids.append(rid)
        types.append(MapLayer.ROADBLOCK)
        polys.append(map_api.roadblock(rid).polygon)
    for layer in (NuPlanLayer.ROADBLOCK, NuPlanLayer.ROADBLOCK_CONNECTOR):
        for bid in found[layer]:
            block = (
                map_api.roadblock(bid) if layer == NuPlanLayer.ROADBLOCK else map_api.roadblock_connector(bid)
            )
            lane_layer = MapLayer.LANE if layer == NuPlanLayer.ROADBLOCK else MapLayer.LANE_CONNECTOR
            for lane_id in block.interior_ids:
                ids.append(lane_id)
                types.append(lane_layer)
                polys.append(interior_edge(map_api, block, lane_id).polygon)
    for layer in (NuPlanLayer.INTERSECTION, NuPlanLayer.CARPARK_AREA):
        for oid in found[layer]:
            ids.append(oid)
            types.append(_NUPLAN_TO_STATE_LAYER[layer])
            polys.append(map_api.polygon(layer, oid))
    arr = np.empty(len(polys), dtype=object)
    arr[:] = polys
    return DrivableMap(tuple(ids), tuple(types), arr)


# ------------------------------------------------------------------------------ forecast observation
class ForecastObservation:
    """PDM-Closed's constant-velocity observation (``PDMObservation.update``).

    Token order is NAVSIM's: static objects (nearest first), then vehicles, pedestrians, bicycles
    (each nearest first), then red lights. Map ``k`` is at ``k * 0.2 s``; 10 Hz step ``t`` reads map
    ``t // 2``.
    """

    def __init__(
        self,
        tracks: TrackBoxes,
        rear_axle: np.ndarray,
        traffic_lights: Sequence[tuple[int, bool]],
        route_lane_polygons: Mapping[str, shapely.Geometry],
        pdm: PDMClosedConfig = DEFAULT_PDM_CLOSED,
        config: PDMSConfig = DEFAULT_CONFIG,
        previously_collided: frozenset[str] = frozenset(),
    ) -> None:
        center = ego_center_xy(rear_axle, config)
        keep = [
            i
            for i, t in enumerate(tracks.types)
            if t != "ego"
            and not float(np.hypot(*(center - tracks.centers_xy[i]))) > pdm.map_radius_m
            and tracks.tokens[i] not in previously_collided
        ]

        def nearest(idx: list[int], cap: int) -> list[int]:
            if not idx:
                return []
            d = ((tracks.centers_xy[idx] - center[None]) ** 2.0).sum(axis=-1) ** 0.5
            return [idx[i] for i in np.argsort(d)][:cap]

        static = nearest([i for i in keep if tracks.types[i] not in AGENT_TYPES], MAX_STATIC_OBJECTS)
        dynamic: list[int] = []
        for kind, cap in MAX_DYNAMIC_OBJECTS.items():
            dynamic += nearest([i for i in keep if tracks.types[i] == kind], cap)
        self.static_idx, self.dynamic_idx = static, dynamic
        order = static + dynamic
        self.object_tokens: tuple[str, ...] = tuple(tracks.tokens[i] for i in order)
        self.object_types: tuple[str, ...] = tuple(tracks.types[i] for i in order)
        self.centers_xy = tracks.centers_xy[order].reshape(-1, 2)
        self.headings_rad = tracks.headings_rad[order]
        self.lengths_m = tracks.lengths_m[order]
        self.widths_m = tracks.widths_m[order]
        self.velocities_mps = tracks.velocities_mps[order].reshape(-1, 2)
        self.speeds_mps = np.hypot(self.velocities_mps[:, 0], self.velocities_mps[:, 1])
        # constant-velocity displacement per second along the box heading (flipped if driving backwards)
        dxy = np.zeros((len(order), 2))
        n_static = len(static)
        if dynamic:
            vel = self.velocities_mps[n_static:]
            heading = self.headings_rad[n_static:]
            forward = np.abs(normalize_angle(heading - np.arctan2(vel[:, 1], vel[:, 0]))) < np.pi / 2
            track_heading = np.where(forward, heading, normalize_angle(heading + np.pi))
            dxy[n_static:] = (
                np.stack([np.cos(track_heading), np.sin(track_heading)], axis=-1)
                * self.speeds_mps[n_static:, None]
            )
        self.dxy_mps = dxy
        # red lights on the route: the polygon of the on-route lane (connector) with that id
        red_tokens, red_polys = [], []
        for connector_id, is_red in traffic_lights:
            cid = str(connector_id)
            if is_red and cid in route_lane_polygons:
                red_tokens.append(f"{RED_LIGHT_TOKEN}_{cid}")
                red_polys.append(route_lane_polygons[cid])
        self.red_light_tokens = tuple(red_tokens)
        self._tokens = self.object_tokens + self.red_light_tokens
        corners0 = box_corners(self.centers_xy, self.headings_rad, self.lengths_m, self.widths_m)  # (n, 4, 2)
        samples = np.arange(
            0, pdm.observation_samples + pdm.observation_sample_res, pdm.observation_sample_res
        )
        self.map_times_s = np.array([float(s) * pdm.interval_s for s in samples])
        red_arr = np.empty(len(red_polys), dtype=object)
        red_arr[:] = red_polys
        self.red_light_polygons = red_arr
        self._maps: list[np.ndarray] = []
        self._trees: list[shapely.STRtree] = []
        for dt in self.map_times_s:
            corners = corners0 + dt * dxy[:, None, :]
            polys = (
                shapely.polygons(np.concatenate([corners, corners[:, :1]], axis=1))
                if len(order)
                else np.empty(0, dtype=object)
            )
            all_polys = np.concatenate([np.asarray(polys, dtype=object).reshape(-1), red_arr])
            self._maps.append(all_polys)
            self._trees.append(shapely.STRtree(all_polys, node_capacity=10))
        self._res = pdm.observation_sample_res
        self._centroids: dict[int, np.ndarray] = {}
        # objects touching the ego at t = 0 (a red light only when the ego is within it)
        footprint = ego_footprint(rear_axle, config)
        collided = []
        for j in np.sort(self._trees[0].query(footprint, predicate="intersects")):
            token = self._tokens[int(j)]
            if RED_LIGHT_TOKEN in token and not footprint.within(self._maps[0][int(j)]):
                continue
            collided.append(token)
        self.collided_tokens = frozenset(collided) | frozenset(previously_collided)
        self.collided_order = tuple(collided)
        #: per token position, for :meth:`lead_speeds_mps` (built on its first call)
        self._lead_table: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    # --- ForecastOccupancy protocol
    def map_index(self, time_idx: int) -> int:
        return time_idx // self._res

    def tokens_at(self, time_idx: int) -> tuple[str, ...]:
        return self._tokens

    def polygons_at(self, time_idx: int) -> np.ndarray:
        return self._maps[self.map_index(time_idx)]

    def centroids_at(self, time_idx: int) -> np.ndarray:
        """``(K,)`` shapely centroids of :meth:`polygons_at` (computed once per map)."""
        i = self.map_index(time_idx)
        if i not in self._centroids:
            self._centroids[i] = shapely.centroid(self._maps[i])
        return self._centroids[i]

    def intersecting(self, time_idx: int, geometry: shapely.Geometry) -> np.ndarray:
        return np.sort(self._trees[self.map_index(time_idx)].query(geometry, predicate="intersects"))

    def intersecting_each(self, time_idx: int, geometries: np.ndarray) -> list[np.ndarray]:
        """:meth:`intersecting` of each of ``(G,)`` geometries, in one tree query."""
        pairs = self._trees[self.map_index(time_idx)].query(geometries, predicate="intersects")
        order = np.lexsort((pairs[1], pairs[0]))
        which, hits = pairs[0][order], pairs[1][order]
        bounds = np.searchsorted(which, np.arange(len(geometries) + 1))
        return [hits[bounds[g]:bounds[g + 1]] for g in range(len(geometries))]

    def lead_speed_mps(self, token: str, ego_heading_rad: float) -> float:
        """The speed a leader ``token`` writes, seen from an ego heading: ``|v| cos(heading - ego)`` of
        the first object of that token at t = 0 for agents, 0 for static objects."""
        i = self.object_tokens.index(token)
        if self.object_types[i] not in AGENT_TYPES:
            return 0.0
        return float(self.speeds_mps[i] * np.cos(normalize_angle(self.headings_rad[i] - ego_heading_rad)))

    def lead_speeds_mps(self, positions: np.ndarray, ego_headings_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`lead_speed_mps` of ``tokens_at()[positions]`` from ``(n,)`` ego headings at once:
        ``(speeds (n,), writes (n,) bool)``; ``writes`` is False for a token that names a red light (it
        writes no speed; its speed entry is 0)."""
        table = self._lead_table
        if table is None:  # per token position: the first object of that token (tuple.index), agent or not
            first: dict[str, int] = {}
            for j, t in enumerate(self.object_tokens):
                first.setdefault(t, j)
            writes_of = np.array([RED_LIGHT_TOKEN not in t for t in self._tokens], dtype=bool)
            obj_of = np.array([first.get(t, -1) if w else -1 for t, w in zip(self._tokens, writes_of)], dtype=np.intp)
            agent_of = np.array([self.object_types[i] in AGENT_TYPES if i >= 0 else False for i in obj_of], dtype=bool)
            table = self._lead_table = (writes_of, obj_of, agent_of)
        writes_of, obj_of, agent_of = table
        positions = np.asarray(positions, dtype=np.intp)
        writes = writes_of[positions]
        obj = obj_of[positions]
        agent = agent_of[positions]
        speeds = np.zeros(len(positions), dtype=np.float64)
        if agent.any():
            i = obj[agent]
            speeds[agent] = self.speeds_mps[i] * np.cos(normalize_angle(self.headings_rad[i] - ego_headings_rad[agent]))
        return speeds, writes

    # --- the shared scorer's view
    def scoring_observation(self, num_steps: int = 51, config: PDMSConfig = DEFAULT_CONFIG) -> Observation:
        """The forecast as the scorer's :class:`Observation` (step ``s`` = map ``s // 2``).

        Red lights are left out (NC and TTC skip them) and so are the collided tokens (NAVSIM
        seeds both ignore sets with them, which is the same as removing them).
        """
        keep = [i for i, t in enumerate(self.object_tokens) if t not in self.collided_tokens]
        steps = np.arange(num_steps) // self._res
        dt = self.map_times_s[steps]  # (S,)
        centers = self.centers_xy[keep][None] + dt[:, None, None] * self.dxy_mps[keep][None]
        m = len(keep)
        return Observation.from_boxes(
            [self.object_tokens[i] for i in keep],
            [self.object_types[i] for i in keep],
            centers,
            np.broadcast_to(self.headings_rad[keep], (num_steps, m)),
            self.lengths_m[keep],
            self.widths_m[keep],
            np.broadcast_to(self.velocities_mps[keep], (num_steps, m, 2)),
            None,
            config,
        )


# ----------------------------------------------------------------------------------------- planner
@dataclass(frozen=True, eq=False)
class PDMClosedResult:
    """What PDM-Closed leaves behind for the metric cache.

    Attributes:
        poses: ``(51, 3)`` global rear-axle poses at ``times_us`` (t = 0..5 s, 0.1 s); pose 0 is the
            ego projected onto the chosen path.
        times_us: ``(51,)`` int64, ``t0 + k * 100000``.
        route_roadblock_ids: corrected, deduplicated route; route_lane_ids its lanes (NAVSIM order).
        centerline: ``(M, 3)`` discrete centerline (x, y, heading), global frame.
        centerline_lane_ids: the lanes the Dijkstra search chained.
        starting_lane_id: the lane PDM-Closed started from; speed_limit_mps its limit (None if unset).
        drivable: the drivable map (also the scoring map).
        proposals: ``(15, 41, 3)`` the unrolled proposals; scores ``(15,)``; best the argmax.
        collided_tokens: objects touching the ego at t = 0 (ignored by PDM-Closed).
    """

    poses: np.ndarray
    times_us: np.ndarray
    route_roadblock_ids: tuple[str, ...]
    route_lane_ids: tuple[str, ...]
    centerline: np.ndarray
    centerline_lane_ids: tuple[str, ...]
    starting_lane_id: str
    speed_limit_mps: float | None
    drivable: DrivableMap
    proposals: np.ndarray
    scores: np.ndarray
    best: int
    collided_tokens: tuple[str, ...]
    metrics: MetricArrays | None = None
    #: NAVSIM v2's choice: its proposal scores ``(K,)``, the chosen index and that proposal extended to 5 s
    v2_scores: np.ndarray | None = None
    v2_best: int | None = None
    v2_poses: np.ndarray | None = None

    def map_context(self) -> MapContext:
        return MapContext(
            self.drivable.ids,
            self.drivable.types,
            self.drivable.polygons,
            frozenset(self.route_lane_ids),
            self.centerline,
        )


def score_proposal_set(metrics: MetricArrays, config: PDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
    """``PDMScorer._aggregate_scores`` over all K proposals (EP normalised by the max over all K)."""
    mult = metrics.multiplier
    masked = metrics.progress_raw_m * mult
    max_m = float(np.max(masked))
    if max_m > config.progress_distance_threshold_m:
        ep = masked / max_m
    else:
        ep = np.ones(len(masked))
        ep[mult == 0.0] = 0.0
    weights = np.array(config.weights, dtype=np.float64)
    weighted = np.stack(
        [ep, metrics.time_to_collision_within_bound, metrics.comfort, metrics.driving_direction_compliance]
    )
    weighted_score = (weighted * weights[:, None]).sum(axis=0) / weights.sum()
    return mult * weighted_score


def run_pdm_closed(
    scene: Scene, pdm: PDMClosedConfig = DEFAULT_PDM_CLOSED, config: PDMSConfig = DEFAULT_CONFIG, v2: bool = False
) -> PDMClosedResult:
    """Plan once at the current frame of ``scene`` (needs ``scene.map_api``). ``v2``: also NAVSIM v2's choice
    (``v2_scores``, ``v2_best``, ``v2_poses``; what a metric cache stores for EPDMS, not what the agent drives).

    Raises:
        RouteError: the route is empty or names ids that are not in the map.
    """
    if scene.map_api is None:
        raise RouteError(f"scene {scene.token}: no map loaded (SceneLoader needs a maps root)")
    map_api: NuPlanMap = scene.map_api
    frame = scene.current_frame
    init = initial_ego_state(frame)
    rear_axle = init[:3].copy()
    center = ego_center_xy(rear_axle, config)

    # 1. route: NAVSIM loads the logged route, corrects it with the ego pose, reloads it
    route = load_route(map_api, frame.roadblock_ids)
    route = load_route(map_api, correct_route(rear_axle, map_api, route))
    if not route.lane_ids:
        raise RouteError(f"scene {scene.token}: the corrected route has no lanes")
    # 2. drivable map around the ego centre
    drivable = drivable_map(map_api, center, pdm.map_radius_m)
    # 3. forecast observation
    route_polygons = {lane.id: lane.polygon for lane in route.lanes}
    forecast = ForecastObservation(
        frame_tracks(frame), rear_axle, frame.traffic_lights, route_polygons, pdm, config
    )
    # 4. starting lane, centerline, paths
    footprint = ego_footprint(rear_axle, config)
    lane = starting_lane(
        map_api, route, rear_axle, footprint, center, drivable.ids_intersecting_point(rear_axle)
    )
    centerline, centerline_lanes = discrete_centerline(map_api, route, lane)
    paths = [PDMPath(centerline)] + [PDMPath(parallel_path(centerline, o)) for o in pdm.lateral_offsets_m]
    # 5. IDM proposals
    generator = ProposalGenerator(
        paths,
        pdm.idm.target_speeds_mps(lane.speed_limit_mps),
        forecast,
        pdm.idm,
        config,
        pdm.trajectory_num_poses,
        pdm.interval_s,
    )
    generator.generate(rear_axle, float(init[State.VELOCITY_X]), pdm.proposal_num_poses)
    proposals = generator.poses[:, : pdm.proposal_num_poses + 1].copy()
    # 6. simulate and score the proposals against the forecast
    refs = np.zeros(proposals.shape[:2] + (len(State),))
    refs[..., : State.HEADING + 1] = proposals
    drivable_context = MapContext(
        drivable.ids, drivable.types, drivable.polygons, frozenset(route.lane_ids), centerline
    )
    states = simulate(refs, init, config)
    scoring_observation = forecast.scoring_observation(config.num_observation_steps, config)
    metrics = score_states(states, scoring_observation, drivable_context, config)
    scores = score_proposal_set(metrics, config)
    best = int(np.argmax(scores))
    # 7. extend the best proposal to 5 s
    poses = generator.extend(best)
    v2_scores = v2_best = v2_poses = None
    if v2:  # NAVSIM v2's PDM-Closed chooses with v2's scorer (TLC, DDC as a multiplier, LK, ...): its own plan
        v2_scores = pdm_closed_scores_v2(states, scoring_observation, drivable_context, forecast, config, metrics)
        v2_best = int(np.argmax(v2_scores))
        v2_poses = poses if v2_best == best else generator.extend(v2_best)
    times = frame.timestamp_us + np.arange(pdm.trajectory_num_poses + 1, dtype=np.int64) * int(
        pdm.interval_s * 1e6
    )
    return PDMClosedResult(
        poses=poses,
        times_us=times,
        route_roadblock_ids=route.roadblock_ids,
        route_lane_ids=route.lane_ids,
        centerline=centerline,
        centerline_lane_ids=tuple(centerline_lanes),
        starting_lane_id=lane.id,
        speed_limit_mps=lane.speed_limit_mps,
        drivable=drivable,
        proposals=proposals,
        scores=scores,
        best=best,
        collided_tokens=forecast.collided_order,
        metrics=metrics,
        v2_scores=v2_scores,
        v2_best=v2_best,
        v2_poses=v2_poses,
    )


def pdm_closed_scores_v2(states: np.ndarray, observation: Observation, drivable_context: MapContext,
                         forecast: ForecastObservation, config: PDMSConfig = DEFAULT_CONFIG,
                         base: MetricArrays | None = None) -> np.ndarray:
    """NAVSIM v2's scores of PDM-Closed's proposals (``AbstractPDMClosedPlanner._get_closed_loop_trajectory``
    takes the ``pdm_score`` column of v2's ``score_proposals``, called without a past, so HC = 1): the
    forecast's red lights count for TLC at every step. ``base``: v1.1's metrics of the same states (reused,
    see :func:`~navsafe.pdms.epdms.v2_metrics`)."""
    from navsafe.pdms.epdms import proposal_scores_v2, v2_metrics

    reds = [(poly, np.ones(states.shape[1], dtype=bool)) for poly in forecast.red_light_polygons]
    return proposal_scores_v2(v2_metrics(states, observation, drivable_context, reds, None, config, base=base))


# ------------------------------------------------------------------------------------------ agent
class PDMClosedAgent(SensorlessAgent):
    """PDM-Closed as a (privileged) agent: 8 poses at 0.5 s in the ego frame from its 0.1 s plan.

    Needs the scene (route, map, boxes), so ``requires_scene = True`` (local evaluation only).
    """

    requires_scene = True

    def __init__(
        self, pdm: PDMClosedConfig = DEFAULT_PDM_CLOSED, config: PDMSConfig = DEFAULT_CONFIG
    ) -> None:
        self.pdm = pdm
        self.config = config
        self.sampling = DEFAULT_SAMPLING

    def name(self) -> str:
        return "pdm_closed"

    def compute_trajectory(self, agent_input: AgentInput, scene: Scene | None = None) -> Trajectory:
        result = run_pdm_closed(self._need_scene(scene), self.pdm, self.config)
        step = round(self.sampling.interval_s / self.pdm.interval_s)
        idx = step * np.arange(1, self.sampling.num_poses + 1)
        if idx[-1] >= len(result.poses):
            raise NavsafeError(
                f"PDMClosedAgent: plan of {len(result.poses)} poses is shorter than the output horizon"
            )
        local = global_to_ego(result.poses[idx], scene.current_frame.ego_status.ego_pose)
        return Trajectory(local, self.sampling)
