"""Procedural road networks: nuPlan map layers (through ``MapBuilder``) and the lane graph the
traffic simulation drives on, built from the same geometry so the two always agree.

Frames: local map metres (x east, y north) of one map location; the written GPKG adds the
location's UTM origin. Right-hand traffic. Lane ``index`` 0 is the left-most lane.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import shapely

from navsafe.data.map_builder import MapBuilder
from navsafe.errors import NavsafeError


def resample_polyline(xy: np.ndarray, spacing_m: float = 1.0) -> np.ndarray:
    """``(M, 2)`` polyline resampled at about ``spacing_m`` (end points kept)."""
    xy = np.asarray(xy, dtype=np.float64)
    seg = np.hypot(*np.diff(xy, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, int(math.ceil(s[-1] / spacing_m)) + 1)
    t = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1])])


def bezier(p0, h0: float, p3, h3: float, spacing_m: float = 1.0) -> np.ndarray:
    """Cubic Bezier from point ``p0`` with heading ``h0`` to ``p3`` with heading ``h3``."""
    p0, p3 = np.asarray(p0, float), np.asarray(p3, float)
    chord = float(np.hypot(*(p3 - p0)))
    p1 = p0 + chord / 3.0 * np.array([math.cos(h0), math.sin(h0)])
    p2 = p3 - chord / 3.0 * np.array([math.cos(h3), math.sin(h3)])
    t = np.linspace(0.0, 1.0, 200)[:, None]
    dense = (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t**2 * p2 + t**3 * p3
    return resample_polyline(dense, spacing_m)


def arc(center, radius_m: float, start_rad: float, end_rad: float, spacing_m: float = 1.0) -> np.ndarray:
    """Circular arc from angle ``start_rad`` to ``end_rad`` (counter-clockwise if end > start)."""
    n = max(3, int(abs(end_rad - start_rad) * radius_m / spacing_m) + 1)
    a = np.linspace(start_rad, end_rad, n)
    return np.column_stack([center[0] + radius_m * np.cos(a), center[1] + radius_m * np.sin(a)])


@dataclass
class SimEdge:
    """A lane or lane connector of the simulation graph (local frame)."""

    id: str
    kind: str  # "lane" | "connector"
    xy: np.ndarray  # (M, 2)
    speed_limit_mps: float
    roadblock_id: str
    successors: list[str] = field(default_factory=list)
    predecessors: list[str] = field(default_factory=list)
    light_group: str | None = None  # connectors of signalised junctions
    stop_at_end: bool = False  # lanes ending at a stop line / yield line
    left_id: str | None = None
    right_id: str | None = None
    turn: str = "straight"

    def __post_init__(self) -> None:
        seg = np.hypot(*np.diff(self.xy, axis=0).T)
        self.s = np.concatenate([[0.0], np.cumsum(seg)])
        d = np.diff(self.xy, axis=0)
        h = np.arctan2(d[:, 1], d[:, 0])
        self.heading = np.concatenate([h, h[-1:]])

    @property
    def length_m(self) -> float:
        return float(self.s[-1])


@dataclass
class Site:
    """A place on a map where scenarios happen: its kind, centre and the edges that start routes."""

    kind: str
    name: str
    center: tuple[float, float]
    entry_lanes: list[str]
    info: dict = field(default_factory=dict)


class RoadNetwork:
    """Accumulates sites on one map location: map layers and the simulation lane graph."""

    def __init__(self, location: str, origin_xy_m: tuple[float, float], params: dict) -> None:
        self.location = location
        self.params = params
        self.builder = MapBuilder(location, origin_xy_m=origin_xy_m)
        self.edges: dict[str, SimEdge] = {}
        self.sites: list[Site] = []
        self.light_groups: dict[str, list[str]] = {}  # group -> connector ids
        self.signals: dict[str, dict] = {}  # intersection name -> {"groups": [...], "cycle": ...}
        self.crosswalks: list[np.ndarray] = []  # (4, 2) polygons, for pedestrians
        self.walk_paths: list[np.ndarray] = []
        self.static_polygons: list[tuple[str, np.ndarray]] = []  # (kind, xy) ground marks for rendering

    # ------------------------------------------------------------------------------ primitives
    def add_roadblock(self) -> str:
        return self.builder.add_roadblock()

    def add_lane(self, roadblock: str, xy: np.ndarray, width_m: float, speed_mps: float, index: int,
                 stop_at_end: bool = False) -> str:
        xy = resample_polyline(xy, 1.0)
        lane_id = self.builder.add_lane(roadblock, xy, width_m=width_m, index=index, speed_limit_mps=speed_mps)
        self.edges[lane_id] = SimEdge(lane_id, "lane", xy, speed_mps, roadblock, stop_at_end=stop_at_end)
        return lane_id

    def add_connector(self, from_lane: str, to_lane: str, width_m: float, intersection: str | None,
                      light_group: str | None = None, stop_lines: tuple[str, ...] = (),
                      xy: np.ndarray | None = None, turn: str = "straight") -> str:
        a, b = self.edges[from_lane], self.edges[to_lane]
        if xy is None:
            xy = bezier(a.xy[-1], a.heading[-1], b.xy[0], b.heading[0])
        cid = self.builder.add_lane_connector(
            from_lane, to_lane, baseline=xy, intersection_id=intersection, width_m=width_m,
            speed_limit_mps=min(a.speed_limit_mps, b.speed_limit_mps), traffic_light_stop_line_ids=stop_lines,
        )
        edge = SimEdge(cid, "connector", np.asarray(xy, float), min(a.speed_limit_mps, b.speed_limit_mps),
                       roadblock_id="", light_group=light_group, turn=turn)
        edge.successors.append(to_lane)
        edge.predecessors.append(from_lane)
        a.successors.append(cid)
        b.predecessors.append(cid)
        self.edges[cid] = edge
        if light_group is not None:
            self.light_groups.setdefault(light_group, []).append(cid)
        return cid

    def link_lanes(self, left: str, right: str) -> None:
        self.edges[left].right_id = right
        self.edges[right].left_id = left

    def add_walkway_strip(self, a, b, width_m: float) -> None:
        line = shapely.LineString([a, b])
        self.builder.add_walkway(line.buffer(width_m / 2, cap_style="flat"))
        self.walk_paths.append(np.array([a, b], dtype=float))

    # --------------------------------------------------------------------------- composite sites
    def add_road(self, start, heading_rad: float, length_m: float, lanes_each_way: tuple[int, int],
                 name: str, two_way: bool = True, curvature_1pm: float | np.ndarray = 0.0) -> dict:
        """A straight, curved (constant ``curvature_1pm``) or winding (``curvature_1pm`` an array,
        one value per metre, ``length_m`` ignored) road; returns lane ids per direction, left-most first.

        Forward direction: lanes from ``start`` along ``heading_rad``; backward: the opposite
        carriageway (if ``two_way``).
        """
        w = self.params["lane_width_m"]
        v = self.params["speed_mps"]
        n_fwd, n_bwd = lanes_each_way
        if np.ndim(curvature_1pm) == 0:
            s = np.linspace(0.0, length_m, max(2, int(length_m) + 1))
            if abs(curvature_1pm) < 1e-9:
                cx = start[0] + s * math.cos(heading_rad)
                cy = start[1] + s * math.sin(heading_rad)
                hd = np.full_like(s, heading_rad)
            else:
                hd = heading_rad + curvature_1pm * s
                cx = start[0] + (np.sin(hd) - math.sin(heading_rad)) / curvature_1pm
                cy = start[1] - (np.cos(hd) - math.cos(heading_rad)) / curvature_1pm
        else:  # a curvature profile, one value per metre of road
            cx, cy, hd = integrate_curvature(start, heading_rad, np.asarray(curvature_1pm, float))
        centre = np.column_stack([cx, cy])
        normal = np.column_stack([-np.sin(hd), np.cos(hd)])  # left
        out: dict[str, list[str]] = {"fwd": [], "bwd": []}
        rb = self.add_roadblock()
        for k in range(n_fwd):  # forward lanes are right of the centre line; k = 0 left-most
            off = -(k + 0.5) * w if two_way else ((n_fwd - 1) / 2 - k) * w
            out["fwd"].append(self.add_lane(rb, centre + normal * off, w, v, k))
        for a, b in zip(out["fwd"], out["fwd"][1:]):
            self.link_lanes(a, b)
        if two_way and n_bwd:
            rb2 = self.add_roadblock()
            for k in range(n_bwd):
                off = (k + 0.5) * w
                out["bwd"].append(self.add_lane(rb2, (centre + normal * off)[::-1], w, v, k))
            for a, b in zip(out["bwd"], out["bwd"][1:]):
                self.link_lanes(a, b)
        half = (n_fwd if two_way else n_fwd / 2) * w
        left_edge = centre + normal * ((n_bwd * w) if two_way else half)
        right_edge = centre - normal * half
        walk = 3.0
        self.builder.add_walkway(shapely.LineString(left_edge).buffer(walk, single_sided=True))
        self.builder.add_walkway(shapely.LineString(right_edge[::-1]).buffer(walk, single_sided=True))
        self.walk_paths.append(left_edge + normal * walk / 2)
        self.walk_paths.append(right_edge - normal * walk / 2)
        return out

    def add_four_way(self, center, name: str, arm_length_m: float, lanes: int = 2, signalized: bool = True,
                     rotation_rad: float = 0.0, arms: tuple[int, ...] = (0, 1, 2, 3)) -> Site:
        """A four-way junction with ``lanes`` lanes each way on 4 arms, lane connectors for
        straight / left / right, crosswalks, stop lines and (if ``signalized``) traffic lights in
        two phases (arms 0/2 and 1/3). ``arms=(0, 1, 2)`` makes a T-junction: the road 0-2 runs
        through, arm 1 ends at it, and beyond the box where arm 3 would be is off the road."""
        w = self.params["lane_width_m"]
        v = self.params["speed_mps"]
        cx, cy = center
        r0 = lanes * w + 9.0  # half-size of the junction box; lanes end (and stop) at its edge
        inbound: dict[int, list[str]] = {}
        outbound: dict[int, list[str]] = {}
        box = shapely.Polygon(_rot_square(center, r0, rotation_rad))
        inter = self.builder.add_intersection(box, is_traffic_light=signalized)
        stop_lines: dict[int, str] = {}
        for arm in arms:
            theta = rotation_rad + arm * math.pi / 2
            u = np.array([math.cos(theta), math.sin(theta)])
            n = np.array([-u[1], u[0]])
            c = np.array([cx, cy])
            rb_in, rb_out = self.add_roadblock(), self.add_roadblock()
            inbound[arm], outbound[arm] = [], []
            for k in range(lanes):
                off = (k + 0.5) * w
                p_far, p_near = c + u * (r0 + arm_length_m) + n * off, c + u * r0 + n * off
                inbound[arm].append(self.add_lane(rb_in, np.array([p_far, p_near]), w, v, k, stop_at_end=True))
                q_near, q_far = c + u * r0 - n * off, c + u * (r0 + arm_length_m) - n * off
                outbound[arm].append(self.add_lane(rb_out, np.array([q_near, q_far]), w, v, k))
            for seq in (inbound[arm], outbound[arm]):
                for a, b in zip(seq, seq[1:]):
                    self.link_lanes(a, b)
            # crosswalk across the arm inside the box (beyond the stop line, as in nuPlan maps);
            # stop line on the inbound lanes' ends
            cw = shapely.Polygon([c + u * (r0 - 4.5) + n * lanes * w, c + u * (r0 - 1.5) + n * lanes * w,
                                  c + u * (r0 - 1.5) - n * lanes * w, c + u * (r0 - 4.5) - n * lanes * w])
            self.builder.add_crosswalk(cw)
            self.crosswalks.append(np.asarray(cw.exterior.coords)[:4])
            sl = shapely.Polygon([c + u * r0 + n * lanes * w, c + u * (r0 + 0.5) + n * lanes * w,
                                  c + u * (r0 + 0.5), c + u * r0])
            stop_lines[arm] = self.builder.add_stop_line(sl)
            # sidewalks along the arm
            for side in (1, -1):
                a = c + u * (r0 - 4.5) + side * n * (lanes * w + 1.5)
                b = c + u * (r0 + arm_length_m) + side * n * (lanes * w + 1.5)
                self.add_walkway_strip(a, b, 3.0)
        groups: list[str] = []
        for arm in arms:
            group = f"{name}/phase{arm % 2}" if signalized else None
            if group and group not in groups:
                groups.append(group)
            stops = (stop_lines[arm],) if signalized else ()
            straight, left, right = (arm + 2) % 4, (arm + 3) % 4, (arm + 1) % 4
            if straight in arms:
                for k in range(lanes):
                    self.add_connector(inbound[arm][k], outbound[straight][k], w, inter, group, stops, turn="straight")
            if left in arms:
                self.add_connector(inbound[arm][0], outbound[left][0], w, inter, group, stops, turn="left")
            if right in arms:
                self.add_connector(inbound[arm][-1], outbound[right][-1], w, inter, group, stops, turn="right")
        if signalized:
            self.signals[name] = {"groups": groups, **self.params["signal"]}
        site = Site("four_way", name, (cx, cy), [lid for arm in arms for lid in inbound[arm]],
                    {"inbound": inbound, "outbound": outbound, "signalized": signalized, "r0": r0,
                     "arm_length_m": arm_length_m, "arms": tuple(arms)})
        self.sites.append(site)
        return site

    # ------------------------------------------------------------------------------------ write
    SHOULDER_M = 1.0

    def finalize(self) -> None:
        """Give every roadblock without an explicit polygon its lanes' union plus a shoulder, so a
        car tracking a lane's edge stays on the drivable area (roadblocks are NAVSIM's road)."""
        lanes_of: dict[str, list[SimEdge]] = {}
        for e in self.edges.values():
            if e.kind == "lane":
                lanes_of.setdefault(e.roadblock_id, []).append(e)
        w = self.params["lane_width_m"]
        for rb, lanes in lanes_of.items():
            if self.builder.has_roadblock_polygon(rb):
                continue
            parts = [shapely.LineString(e.xy).buffer(w / 2 + self.SHOULDER_M, cap_style="flat") for e in lanes]
            self.builder.set_roadblock_polygon(rb, shapely.union_all(parts).buffer(0.01).buffer(-0.01))

    def write(self, maps_root) -> None:
        self.finalize()
        self.builder.write(maps_root)


def _rot_square(center, half: float, rot: float) -> np.ndarray:
    c, s = math.cos(rot), math.sin(rot)
    pts = np.array([[half, half], [-half, half], [-half, -half], [half, -half]])
    return np.column_stack([center[0] + c * pts[:, 0] - s * pts[:, 1], center[1] + s * pts[:, 0] + c * pts[:, 1]])


def integrate_curvature(start, heading_rad: float, curvature_1pm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre line ``(x, y, heading)`` of a road whose curvature is given per metre (1 m steps,
    midpoint rule), starting at ``start`` with ``heading_rad``."""
    hd = heading_rad + np.concatenate([[0.0], np.cumsum(curvature_1pm[:-1])])
    mid = hd + 0.5 * curvature_1pm
    cx = start[0] + np.concatenate([[0.0], np.cumsum(np.cos(mid[:-1]))])
    cy = start[1] + np.concatenate([[0.0], np.cumsum(np.sin(mid[:-1]))])
    return cx, cy, hd


def winding_profile(rng: np.random.Generator, length_m: float, radius_range_m: tuple[float, float] = (45.0, 160.0)) -> np.ndarray:
    """Curvature per metre of a winding road: straights of 25-70 m between curves of 35-90 m
    whose radius lies in ``radius_range_m``, left and right at random (1 m steps)."""
    out: list[np.ndarray] = []
    total = 0
    while total < length_m:
        straight = int(rng.uniform(25.0, 70.0))
        curve = int(rng.uniform(35.0, 90.0))
        kappa = float(rng.choice([-1.0, 1.0])) / float(rng.uniform(*radius_range_m))
        ramp = np.linspace(0.0, 1.0, 10)  # clothoid-like 10 m transitions
        out += [np.zeros(straight), kappa * ramp, np.full(curve, kappa), kappa * ramp[::-1]]
        total += straight + curve + 20
    return np.concatenate(out)[: int(length_m) + 1]


def add_roundabout(net: RoadNetwork, center, name: str, radius_m: float = 16.0, arm_length_m: float = 90.0,
                   n_arms: int = 4, rotation_rad: float = 0.0) -> Site:
    """A single-lane roundabout (counter-clockwise, right-hand traffic) with ``n_arms`` two-way arms.

    Ring lanes run between the arms; passing an arm, entering and leaving are lane connectors
    inside the roundabout's intersection polygon (the ring annulus)."""
    w = net.params["lane_width_m"]
    v = min(net.params["speed_mps"], 11.0)
    v_ring = 7.0
    c = np.asarray(center, float)
    delta = math.asin(min(0.9, (0.5 * w + 3.0) / radius_m))
    ring_outer, ring_inner = radius_m + w / 2 + 0.5, radius_m - w / 2 - 0.5
    stubs = []
    for k in range(n_arms):
        th = rotation_rad + 2 * math.pi * k / n_arms
        uu = np.array([math.cos(th), math.sin(th)])
        nn = np.array([-uu[1], uu[0]])
        r_end = ring_outer + 4.0
        stubs.append(shapely.Polygon([c + uu * (ring_inner + 1.0) + nn * (w + 3.0), c + uu * r_end + nn * (w + 1.0),
                                      c + uu * r_end - nn * (w + 1.0), c + uu * (ring_inner + 1.0) - nn * (w + 3.0)]))
    # drivable out to 2.5 m beyond the ring lane (flared entries / exits, as real roundabouts,
    # their corners rounded with a 4 m radius so a car's body does not sweep over the curb on the
    # way out) and in to a 1.5 m mountable apron around the central island
    flared = shapely.union_all([shapely.Point(c).buffer(ring_outer + 2.5, 64), *stubs])
    annulus = flared.buffer(4.0, 16).buffer(-4.0, 16).difference(shapely.Point(c).buffer(ring_inner - 1.5, 64))
    inter = net.builder.add_intersection(annulus, is_traffic_light=False)
    net.builder.add_walkway(shapely.Point(c).buffer(ring_inner - 2.5, 32))  # central island (not drivable)
    thetas = [rotation_rad + 2 * math.pi * k / n_arms for k in range(n_arms)]
    ring: list[str] = []
    for k, th in enumerate(thetas):
        nxt = thetas[(k + 1) % n_arms] + (2 * math.pi if k == n_arms - 1 else 0.0)
        rb = net.add_roadblock()
        ring.append(net.add_lane(rb, arc(c, radius_m, th + delta, nxt - delta), w, v_ring, 0))
    inbound, outbound = {}, {}
    for k, th in enumerate(thetas):
        u = np.array([math.cos(th), math.sin(th)])
        n = np.array([-u[1], u[0]])
        r0 = ring_outer + 4.0
        rb_in, rb_out = net.add_roadblock(), net.add_roadblock()
        inbound[k] = [net.add_lane(rb_in, np.array([c + u * (r0 + arm_length_m) + n * w / 2, c + u * r0 + n * w / 2]),
                                   w, v, 0, stop_at_end=True)]
        outbound[k] = [net.add_lane(rb_out, np.array([c + u * r0 - n * w / 2, c + u * (r0 + arm_length_m) - n * w / 2]),
                                    w, v, 0)]
        for side in (1, -1):
            net.add_walkway_strip(c + u * (r0 + 2) + side * n * (w + 1.5), c + u * (r0 + arm_length_m) + side * n * (w + 1.5), 3.0)
        cw = shapely.Polygon([c + u * (r0 + 1) + n * w * 1.05, c + u * (r0 + 4) + n * w * 1.05,
                              c + u * (r0 + 4) - n * w * 1.05, c + u * (r0 + 1) - n * w * 1.05])
        net.builder.add_crosswalk(cw)
        net.crosswalks.append(np.asarray(cw.exterior.coords)[:4])
    for k, th in enumerate(thetas):
        prev_ring = ring[(k - 1) % n_arms]
        net.add_connector(prev_ring, ring[k], w, inter, xy=arc(c, radius_m, th - delta, th + delta), turn="ring")
        a, b = net.edges[inbound[k][0]], net.edges[ring[k]]
        net.add_connector(inbound[k][0], ring[k], w, inter, xy=bezier(a.xy[-1], a.heading[-1], b.xy[0], b.heading[0]),
                          turn="enter")
        a, b = net.edges[prev_ring], net.edges[outbound[k][0]]
        net.add_connector(prev_ring, outbound[k][0], w, inter, xy=bezier(a.xy[-1], a.heading[-1], b.xy[0], b.heading[0]),
                          turn="exit")
    site = Site("roundabout", name, tuple(c), [inbound[k][0] for k in inbound],
                {"inbound": inbound, "outbound": outbound, "ring": ring, "radius_m": radius_m, "thetas": thetas})
    net.sites.append(site)
    return site


def add_highway(net: RoadNetwork, start, heading_rad: float, name: str, length_m: float = 460.0,
                lanes: int = 3, entry_at_m: float = 130.0, exit_at_m: float = 300.0) -> Site:
    """A one-way highway carriageway with an entry ramp (from the right, merging into the
    right-most lane at ``entry_at_m``) and, downstream, an exit ramp (diverging to the right at
    ``exit_at_m``); each ramp joins through a lane connector. Highway speed is 1.9x the
    location's urban speed."""
    w = net.params["lane_width_m"] * 1.05
    v = net.params["speed_mps"] * 1.9
    v_ramp = net.params["speed_mps"] * 1.2
    u = np.array([math.cos(heading_rad), math.sin(heading_rad)])
    n = np.array([-u[1], u[0]])
    p0 = np.asarray(start, float)
    bounds = [0.0, entry_at_m, entry_at_m + 80.0, exit_at_m, exit_at_m + 40.0, length_m]
    segs = []
    half_width = lanes * w / 2
    for a, b in zip(bounds, bounds[1:]):
        # the roadblock polygon spans [a, b] so consecutive roadblocks abut (NAVSIM's drivable area
        # is roadblocks, intersections and car parks only: connector gaps would be off-road)
        rb = net.builder.add_roadblock(shapely.Polygon([p0 + u * a + n * half_width, p0 + u * b + n * half_width,
                                                        p0 + u * b - n * half_width, p0 + u * a - n * half_width]))
        ids = []
        for k in range(lanes):
            off = ((lanes - 1) / 2 - k) * w
            ids.append(net.add_lane(rb, np.array([p0 + u * (a + 0.5) + n * off, p0 + u * (b - 0.5) + n * off]), w, v, k))
        for x, y in zip(ids, ids[1:]):
            net.link_lanes(x, y)
        segs.append(ids)
    for s1, s2 in zip(segs, segs[1:]):
        for k in range(lanes):
            net.add_connector(s1[k], s2[k], w, None, turn="straight")
    right_off = -((lanes - 1) / 2) * w
    # entry ramp: approaches from behind on the right, then a connector merges it into the
    # right-most lane at the start of segment 1
    rb = net.add_roadblock()
    ramp_end = p0 + u * (entry_at_m - 35.0) + n * (right_off - w - 1.5)
    back = arc_line(ramp_end, heading_rad + math.pi, 110.0, 1.0 / 90.0)[::-1]  # a curving slip road
    ramp_in = net.add_lane(rb, back, w, v_ramp, 0)
    a, tgt = net.edges[ramp_in], net.edges[segs[1][-1]]
    entry_conn = net.add_connector(ramp_in, segs[1][-1], w, None,
                                   xy=bezier(a.xy[-1], a.heading[-1], tgt.xy[0], tgt.heading[0]), turn="merge")
    # exit ramp: leaves the right-most lane at the end of segment 2 and curves away to the right
    rb = net.add_roadblock()
    ramp_start = p0 + u * (exit_at_m + 35.0) + n * (right_off - w - 1.5)
    ramp_out = net.add_lane(rb, arc_line(ramp_start, heading_rad, 120.0, -1.0 / 75.0), w, v_ramp, 0)  # curves off
    e0, r = net.edges[segs[2][-1]], net.edges[ramp_out]
    exit_conn = net.add_connector(segs[2][-1], ramp_out, w, None,
                                  xy=bezier(e0.xy[-1], e0.heading[-1], r.xy[0], r.heading[0]), turn="exit")
    # the merge and diverge areas are intersections (drivable, as nuPlan's junction areas are)
    for conn in (entry_conn, exit_conn):
        zone = shapely.LineString(net.edges[conn].xy).buffer(w * 0.9, cap_style="flat")
        net.builder.add_intersection(zone.buffer(0.6, join_style="mitre"), is_traffic_light=False)
    site = Site("highway", name, tuple(p0 + u * length_m / 2), [segs[0][k] for k in range(lanes)] + [ramp_in],
                {"segments": segs, "ramp_out": ramp_out, "ramp_in": ramp_in, "exit_conn": exit_conn,
                 "entry_conn": entry_conn, "lanes": lanes, "u": u, "n": n, "p0": p0})
    net.sites.append(site)
    return site


def arc_line(start, heading_rad: float, length_m: float, curvature_1pm: float) -> np.ndarray:
    s = np.linspace(0.0, length_m, max(2, int(length_m) + 1))
    if abs(curvature_1pm) < 1e-9:
        return np.column_stack([start[0] + s * math.cos(heading_rad), start[1] + s * math.sin(heading_rad)])
    h = heading_rad + curvature_1pm * s
    return np.column_stack([start[0] + (np.sin(h) - math.sin(heading_rad)) / curvature_1pm,
                            start[1] - (np.cos(h) - math.cos(heading_rad)) / curvature_1pm])


def add_arterial(net: RoadNetwork, start, heading_rad: float, name: str, length_m: float = 380.0,
                 lanes: int = 2, curvature_1pm: float = 0.0) -> Site:
    """A two-way multi-lane arterial (``lanes`` each way), straight or gently curved."""
    out = net.add_road(start, heading_rad, length_m, (lanes, lanes), name, two_way=True, curvature_1pm=curvature_1pm)
    site = Site("arterial", name, tuple(net.edges[out["fwd"][0]].xy[len(net.edges[out["fwd"][0]].xy) // 2]),
                list(out["fwd"]) + list(out["bwd"]), {"fwd": out["fwd"], "bwd": out["bwd"], "lanes": lanes})
    net.sites.append(site)
    return site


def road_overlaps_itself(start, heading_rad: float, curvature_1pm: np.ndarray, lane_width_m: float) -> bool:
    """Whether a two-way road of one lane each way with this curvature profile
    (:func:`integrate_curvature`) curls back over itself: either lane's polygon (between the centre
    line and the edge ``lane_width_m`` to its side) is not a valid polygon, or the two overlap."""
    cx, cy, hd = integrate_curvature(start, heading_rad, np.asarray(curvature_1pm, float))
    centre = np.column_stack([cx, cy])
    normal = np.column_stack([-np.sin(hd), np.cos(hd)])
    right = shapely.Polygon(np.vstack([centre, (centre - lane_width_m * normal)[::-1]]))
    left = shapely.Polygon(np.vstack([centre + lane_width_m * normal, centre[::-1]]))
    return not (right.is_valid and left.is_valid) or right.intersection(left).area > 1e-3


def clear_winding_profile(rng: np.random.Generator, start, heading_rad: float, length_m: float,
                          lane_width_m: float, tries: int = 50) -> np.ndarray:
    """:func:`winding_profile`, drawn again (from the same ``rng``) while the road would overlap
    itself (:func:`road_overlaps_itself`; about 1 draw in 130 of 900 m). A first draw that is clear
    is returned as it is, so worlds whose roads never overlapped are unchanged."""
    for _ in range(tries):
        kappa = winding_profile(rng, length_m)
        if not road_overlaps_itself(start, heading_rad, kappa, lane_width_m):
            return kappa
    raise NavsafeError(f"no winding road of {length_m:g} m that does not overlap itself in {tries} draws")


def add_winding_road(net: RoadNetwork, start, heading_rad: float, name: str, rng: np.random.Generator,
                     length_m: float = 900.0) -> Site:
    """A two-way rural road, one lane each way, winding through curves of 45-160 m radius, never
    over itself."""
    kappa = clear_winding_profile(rng, start, heading_rad, length_m, net.params["lane_width_m"])
    out = net.add_road(start, heading_rad, length_m, (1, 1), name, two_way=True, curvature_1pm=kappa)
    mid = net.edges[out["fwd"][0]].xy
    site = Site("winding_road", name, tuple(mid[len(mid) // 2]), list(out["fwd"]) + list(out["bwd"]),
                {"fwd": out["fwd"], "bwd": out["bwd"], "lanes": 1})
    net.sites.append(site)
    return site


def add_parking_lot(net: RoadNetwork, origin, heading_rad: float, name: str, length_m: float = 140.0,
                    depth_m: float = 34.0) -> Site:
    """A car park without lanes beside a slow one-way service road (its route). The lot's aisle
    runs parallel to the road; driveways (generic drivable areas) join the two."""
    w = net.params["lane_width_m"]
    u = np.array([math.cos(heading_rad), math.sin(heading_rad)])
    n = np.array([-u[1], u[0]])
    p0 = np.asarray(origin, float)
    rb = net.add_roadblock()
    road = net.add_lane(rb, np.array([p0, p0 + u * length_m]), w, 5.0, 0)
    lot0 = p0 + n * (w / 2 + 3.0)
    lot = shapely.Polygon([lot0, lot0 + u * length_m, lot0 + u * length_m + n * depth_m, lot0 + n * depth_m])
    net.builder.add_carpark_area(lot, heading=math.degrees(heading_rad))
    gap = shapely.Polygon([p0 + n * (w / 2 - 0.2), p0 + u * length_m + n * (w / 2 - 0.2),
                           p0 + u * length_m + n * (w / 2 + 3.2), p0 + n * (w / 2 + 3.2)])
    net.builder.add_generic_drivable_area(gap)
    aisle = lot0 + n * (depth_m / 2)
    site = Site("parking_lot", name, tuple(p0 + u * length_m / 2 + n * depth_m / 2), [road],
                {"road": road, "aisle_start": aisle, "u": u, "n": n, "length_m": length_m, "depth_m": depth_m,
                 "lot": np.asarray(lot.exterior.coords)[:4]})
    net.sites.append(site)
    return site
