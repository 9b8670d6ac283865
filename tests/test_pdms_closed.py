"""PDM-Closed (spec §3.1): NAVSIM's plans on the real-format sample, and hand-built IDM leader cases."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import shapely

from navsafe.agents import load_agent
from navsafe.geometry import global_to_ego
from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.idm import DEFAULT_IDM, ProposalGenerator, ego_footprint, idm_step, leading_rows
from navsafe.pdms.pdm_closed import ForecastObservation, PDMClosedAgent, TrackBoxes, run_pdm_closed
from navsafe.pdms.route import PDMPath
from tests.conftest import REALFORMAT_EXPECTED, REALFORMAT_LOCAL_ORIGIN

EXPECTED = REALFORMAT_EXPECTED
LOCAL_ORIGIN = REALFORMAT_LOCAL_ORIGIN
TOKENS = list(EXPECTED.get("metric_cache", {}))


@pytest.fixture(scope="module")
def loader(realformat_loader):
    return realformat_loader


@pytest.fixture(scope="module")
def plans(loader):
    return {t: (loader.load(t), run_pdm_closed(loader.load(t))) for t in loader.tokens()}


# ---------------------------------------------------------------------------------- NAVSIM parity
@pytest.mark.parametrize("token", TOKENS)
def test_pdm_closed_matches_navsim(plans, token):
    exp = EXPECTED["metric_cache"][token]
    _, plan = plans[token]
    assert len(plan.poses) == exp["pdm_closed_num_states"] == 51
    assert np.all(np.diff(plan.times_us) == 100_000)
    every_1s = plan.poses[::10].copy()
    every_1s[:, :2] -= LOCAL_ORIGIN
    want = np.asarray(exp["pdm_closed_rear_axle_local_every_1s"])
    # expected values are rounded to 1e-4 m / 1e-5 rad
    assert np.abs(every_1s[:, :2] - want[:, :2]).max() < 1e-3
    assert np.abs(every_1s[:, 2] - want[:, 2]).max() < 1e-4
    assert list(plan.route_lane_ids) == exp["route_lane_ids"]


def test_pdm_closed_starts_on_the_path_not_at_the_ego(plans):
    scene, plan = plans[TOKENS[0]]
    ego = scene.current_frame.ego_status.ego_pose
    assert np.hypot(*(plan.poses[0, :2] - ego[:2])) > 0.05  # projected onto the centerline (spec §3 item 2)
    assert plan.scores.shape == (15,) and plan.best == int(np.argmax(plan.scores))


def test_agent_returns_the_plan_at_half_seconds(plans):
    scene, plan = plans[TOKENS[1]]
    agent = load_agent("pdm_closed")
    assert isinstance(agent, PDMClosedAgent) and agent.requires_scene and agent.name() == "pdm_closed"
    traj = agent.compute_trajectory(scene.get_agent_input(), scene)
    assert traj.poses.shape == (8, 3) and traj.poses.dtype == np.float32
    want = global_to_ego(plan.poses[5:41:5], scene.current_frame.ego_status.ego_pose)
    assert np.allclose(traj.poses, want, atol=1e-4)
    with pytest.raises(ValueError, match="needs the scene"):
        agent.compute_trajectory(scene.get_agent_input())


# ------------------------------------------------------------------------------- IDM leader logic
def _tracks(rows: list[tuple[str, str, float, float, float, float, float, float]]) -> TrackBoxes:
    """rows: (token, type, x, y, heading, length, width, speed along heading)."""
    arr = np.array([r[2:] for r in rows], dtype=np.float64).reshape(-1, 6)
    vel = np.stack([arr[:, 5] * np.cos(arr[:, 2]), arr[:, 5] * np.sin(arr[:, 2])], axis=-1)
    return TrackBoxes(
        tuple(r[0] for r in rows),
        tuple(r[1] for r in rows),
        arr[:, :2],
        arr[:, 2],
        arr[:, 3],
        arr[:, 4],
        np.ones(len(rows)),
        vel,
    )


STRAIGHT = PDMPath(np.column_stack([np.arange(201.0), np.zeros(201), np.zeros(201)]))
EGO = np.array([10.0, 0.0, 0.0])  # rear axle on the path, heading along it
EGO_FRONT_X = 10.0 + 4.049  # rear axle + front length (Pacifica)


def _unroll(rows, speed_mps=8.0, targets=(5.0, 10.0), traffic_lights=(), route_polygons=None, steps=6):
    obs = ForecastObservation(_tracks(rows), EGO, traffic_lights, route_polygons or {})
    gen = ProposalGenerator([STRAIGHT], np.asarray(targets), obs)
    gen.generate(EGO, speed_mps, steps)
    return obs, gen


def test_first_step_brakes_on_the_zero_leader_row():
    # NAVSIM quirk: the leader row of step 1 is copied from the zero-initialised step 0
    _, gen = _unroll([])
    assert np.all(gen.leading[:, 1] == 0.0)
    assert np.allclose(gen.idm_states[:, 1, 1], 8.0 - 0.1 * DEFAULT_IDM.decel_max_mps2)
    assert np.allclose(gen.idm_states[:, 1, 0], 10.0 + 0.1 * 8.0)


def test_no_leader_means_path_end_with_half_ego_length():
    _, gen = _unroll(
        [
            ("behind", "vehicle", 0.0, 0.0, 0.0, 4.0, 2.0, 5.0),
            ("side", "pedestrian", 30.0, 5.0, 0.0, 0.5, 0.5, 0.0),
        ]
    )
    assert np.allclose(gen.leading[:, 2], [200.0, 0.0, 5.176 / 2])
    assert np.array_equal(gen.leading[:, 3], gen.leading[:, 2])  # held at odd steps


def test_stopped_vehicle_ahead_is_the_leader_at_footprint_distance():
    _, gen = _unroll(
        [
            ("lead", "vehicle", 40.0, 0.0, 0.0, 4.0, 2.0, 0.0),
            ("behind", "vehicle", 0.0, 0.0, 0.0, 4.0, 2.0, 5.0),
        ]
    )
    ego_progress = gen.idm_states[:, 1, 0]  # step 2 looks from the pose of step 1
    gap = (40.0 - 2.0) - (EGO_FRONT_X + 0.8)
    assert np.allclose(gen.leading[:, 2, 0], ego_progress + gap)
    assert np.all(gen.leading[:, 2, 1:] == 0.0)


def test_moving_leader_speed_is_projected_on_the_ego_heading():
    heading, speed = 0.3, 8.0
    _, gen = _unroll([("mover", "vehicle", 40.0, 0.3, heading, 4.0, 2.0, speed)])
    assert np.allclose(gen.leading[:, 2, 1], speed * np.cos(heading))
    # the forecast moved the box for 0.2 s (map 1) before the distance was measured
    box = shapely.Polygon(
        _box(40.0 + 0.2 * speed * np.cos(heading), 0.3 + 0.2 * speed * np.sin(heading), heading)
    )
    want = ego_footprint(np.array([gen.poses[0, 1, 0], 0.0, 0.0])).distance(box)
    assert np.allclose(gen.leading[:, 2, 0], gen.idm_states[:, 1, 0] + want)


def _box(x, y, h, length=4.0, width=2.0):
    c, s = np.cos(h), np.sin(h)
    return [
        (x + lo * c - la * s, y + lo * s + la * c)
        for lo, la in (
            (length / 2, width / 2),
            (-length / 2, width / 2),
            (-length / 2, -width / 2),
            (length / 2, -width / 2),
        )
    ]


def test_red_light_on_route_stops_the_ego_with_zero_speed_leader():
    connector = shapely.box(30.0, -2.0, 34.0, 2.0)
    obs, gen = _unroll(
        [],
        traffic_lights=[(64001, True), (64002, True), (64003, False)],
        route_polygons={"64001": connector, "64003": connector},
    )
    # 64002 is red but not on the route, 64003 is on the route but green
    assert obs.red_light_tokens == ("red_light_64001",)
    assert np.allclose(gen.leading[:, 2], [gen.idm_states[0, 1, 0] + 30.0 - (EGO_FRONT_X + 0.8), 0.0, 0.0])
    scoring = obs.scoring_observation()
    assert "red_light_64001" not in scoring.track_ids  # NC and TTC skip red lights


def test_objects_touching_the_ego_at_t0_are_ignored():
    obs, gen = _unroll(
        [
            ("overlap", "vehicle", 14.0, 0.5, 0.0, 4.0, 2.0, 0.0),
            ("lead", "vehicle", 60.0, 0.0, 0.0, 4.0, 2.0, 0.0),
        ]
    )
    assert obs.collided_tokens == frozenset({"overlap"})
    gap = (60.0 - 2.0) - (EGO_FRONT_X + 0.8)
    assert np.allclose(gen.leading[:, 2, 0], gen.idm_states[:, 1, 0] + gap)
    assert "overlap" not in obs.scoring_observation().track_ids


def test_object_caps_keep_the_nearest_per_type():
    rows = [(f"car{i}", "vehicle", 20.0 + i, 30.0, 0.0, 4.0, 2.0, 0.0) for i in range(60)]
    rows += [(f"cone{i}", "traffic_cone", 20.0 + i, -30.0, 0.0, 0.5, 0.5, 0.0) for i in range(55)]
    rows += [("far", "vehicle", 200.0, 0.0, 0.0, 4.0, 2.0, 0.0)]
    obs = ForecastObservation(_tracks(rows), EGO, [], {})
    assert obs.object_tokens[:50] == tuple(f"cone{i}" for i in range(50))  # static first, nearest first
    assert obs.object_tokens[50:] == tuple(f"car{i}" for i in range(50))
    assert "far" not in obs.object_tokens  # > 100 m from the ego centre


def test_idm_step_free_road_and_clipping():
    x, v = idm_step(
        np.array([0.0, 0.0]),
        np.array([5.0, 20.0]),
        np.array([1e6, 1e6]),
        np.zeros(2),
        np.zeros(2),
        np.array([10.0, 10.0]),
        0.1,
    )
    s_star = 1.0 + 5.0 * 1.5 + 5.0 * 5.0 / (2 * np.sqrt(1.5 * 3.0))
    a = 1.5 * (1 - 0.5**10 - (s_star / 1e6) ** 2)
    assert np.allclose(x, [0.5, 2.0]) and np.isclose(v[0], 5.0 + 0.1 * a)
    assert np.isclose(v[1], 20.0 - 0.1 * 3.0)  # clipped to -decel_max


def test_pdm_path_interpolation_clips_and_handles_repeated_vertices():
    # two lanes that share a vertex, as concatenated baseline paths do
    a = np.column_stack([np.arange(0.0, 6.0), np.zeros(6), np.zeros(6)])
    b = np.column_stack([np.full(6, 5.0), np.arange(0.0, -6.0, -1.0), np.full(6, -np.pi / 2)])
    path = PDMPath(np.concatenate([a, b]))
    assert path.length == pytest.approx(10.0)
    out = path.interpolate([-1.0, 5.0, 7.0, 99.0])
    assert np.allclose(out[0], [1e-5, 0.0, 0.0])
    assert np.allclose(out[1, :2], [5.0, 0.0]) and np.allclose(out[2], [5.0, -2.0, -np.pi / 2])
    assert np.allclose(out[3, :2], [5.0, -5.0])
    assert np.isfinite(out).all()


def test_ego_inside_a_red_light_marks_it_collided():
    connector = shapely.box(5.0, -3.0, 20.0, 3.0)  # holds the whole ego footprint
    obs, _ = _unroll([], traffic_lights=[(64001, True)], route_polygons={"64001": connector})
    assert obs.collided_tokens == frozenset({"red_light_64001"})
    partial = shapely.box(12.0, -3.0, 20.0, 3.0)  # touches the footprint only: not collided
    obs, _ = _unroll([], traffic_lights=[(64001, True)], route_polygons={"64001": partial})
    assert obs.collided_tokens == frozenset()


# --------------------------------------------------------- NAVSIM's shared leading-agent row
STALE = Path(__file__).parent / "fixtures" / "idm_stale_leader"


def _navsim_leading_rows(progress, speed, writes_speed, led, rear_length):
    """NAVSIM v1.1 ``_update_leading_agents``' loop as written: one array, reused per proposal."""
    row = np.zeros(3)
    out = []
    for p, v, w, has_leader in zip(progress, speed, writes_speed, led):
        row[0] = p
        if has_leader:
            if w:
                row[1] = v
        else:
            row[2] = rear_length
        out.append(row.copy())
    return np.array(out).reshape(-1, 3)


def test_leading_rows_keep_what_an_earlier_proposal_wrote():
    rng = np.random.default_rng(5)
    for n in (0, 1, 2, 5, 9):
        for _ in range(40):
            led = rng.random(n) < 0.5
            writes = led & (rng.random(n) < 0.7)  # the rest of the led ones: red lights
            progress, speed = rng.normal(30, 5, n), rng.normal(0, 6, n)
            got = leading_rows(progress, speed, writes, led, 2.588)
            assert np.array_equal(got, _navsim_leading_rows(progress, speed, writes, led, 2.588))
            fresh = leading_rows(progress, speed, writes, led, 2.588, fresh=True)
            assert np.array_equal(fresh[:, 1], np.where(writes, speed, 0.0))
            assert np.array_equal(fresh[:, 2], np.where(led, 0.0, 2.588))
    # hand-checked: led at -8 m/s, leaderless, red light, led again
    got = leading_rows(np.array([20.0, 200.0, 15.0, 25.0]), np.array([-8.0, 0.0, 0.0, 3.0]),
                       np.array([True, False, False, True]), np.array([True, False, True, True]), 2.5)
    assert got.tolist() == [[20.0, -8.0, 0.0], [200.0, -8.0, 2.5], [15.0, -8.0, 2.5], [25.0, 3.0, 2.5]]


def _stale_scene(name, fresh=False):
    scene = json.loads((STALE / "scenes.json").read_text())[name]
    rows = [(o["token"], o["type"], o["x"], o["y"], o["heading"], o["length"], o["width"], o["speed"])
            for o in scene["objects"]]
    config = PDMSConfig(fresh_leading_agent_row_per_proposal=True) if fresh else DEFAULT_CONFIG  # NAVSIM's
    ego = np.asarray(scene["ego_rear_axle"], dtype=np.float64)
    tracks = _tracks(rows)
    tracks = TrackBoxes(tracks.tokens, tracks.types, tracks.centers_xy, tracks.headings_rad, tracks.lengths_m,
                        tracks.widths_m, np.full(len(rows), 1.5), tracks.velocities_mps)
    obs = ForecastObservation(tracks, ego, [], {}, config=config)
    paths = [PDMPath(np.asarray(p, dtype=np.float64)) for p in scene["paths"]]
    gen = ProposalGenerator(paths, DEFAULT_IDM.target_speeds_mps(scene["speed_limit_mps"]), obs, config=config)
    gen.generate(ego, scene["ego_speed_mps"], 40)
    proposals, leading = gen.poses[:, :41].copy(), gen.leading[:, :41].copy()
    return scene, proposals, leading, gen.extend(scene["extend_proposal"])


@pytest.mark.parametrize("name", sorted(json.loads((STALE / "scenes.json").read_text())))
def test_stale_leader_speed_matches_navsims_generator(name):
    """Golden scene built by hand, its plan from NAVSIM v1.1's own PDMGenerator (make_with_navsim.py)."""
    want = json.loads((STALE / "navsim_plans.json").read_text())["scenes"][name]
    scene, proposals, leading, extended = _stale_scene(name)
    nav_leading = np.asarray(want["leading"])
    # the case is there: a leaderless proposal carrying an earlier proposal's oncoming -8 m/s
    leaderless = nav_leading[..., 2] > 0
    assert np.any(leaderless & (nav_leading[..., 1] < -7.0))
    assert np.abs(leading - nav_leading).max() < 1e-9
    assert np.abs(proposals - np.asarray(want["proposals"])).max() < 1e-9
    assert np.abs(extended - np.asarray(want["extended"])).max() < 1e-9
    # the corrected behaviour is selectable and differs from NAVSIM's
    _, fresh_proposals, fresh_leading, fresh_extended = _stale_scene(name, fresh=True)
    assert np.all(fresh_leading[leaderless, 1] == 0.0)
    assert np.abs(fresh_extended - np.asarray(want["extended"])).max() > 1e-6
    assert np.abs(fresh_proposals - np.asarray(want["proposals"])).max() > 1e-6


# ----------------------------------------------------------------------------- route correction
@pytest.mark.parametrize(
    ("logged", "corrected"),
    [
        (["62105"], ["62101", "65102", "62105"]),  # starts off-route: backward search prepends
        (["62101", "62105"], ["62101", "65102", "62105"]),  # unlinked blocks: the connector is filled in
        (["62101", "65102", "62105", "62101"], ["62101", "65102", "62105"]),  # duplicates dropped
    ],
)
def test_route_correction(plans, logged, corrected):
    from navsafe.pdms.route import correct_route, load_route

    scene, _ = plans[TOKENS[0]]
    rear_axle = scene.current_frame.ego_status.ego_pose
    route = load_route(
        scene.map_api, correct_route(rear_axle, scene.map_api, load_route(scene.map_api, logged))
    )
    assert list(route.roadblock_ids) == corrected
    assert list(route.lane_ids) == ["63101", "63102", "63103", "64104", "63109"]


def test_route_not_in_map_is_a_route_error(plans):
    from navsafe.pdms.route import RouteError, load_route

    scene, _ = plans[TOKENS[0]]
    with pytest.raises(RouteError, match="31337"):
        load_route(scene.map_api, ["62101", "31337"])


def test_intersecting_each_equals_one_query_per_geometry():
    rows = [(f"car{i}", "vehicle", 12.0 + 4.0 * i, (-1.0) ** i * 1.5 * (i % 3), 0.1 * i, 4.5, 1.9, 3.0)
            for i in range(9)] + [("cone", "traffic_cone", 30.0, 0.5, 0.0, 0.5, 0.5, 0.0)]
    obs = ForecastObservation(_tracks(rows), EGO, (), {})
    geometries = np.empty(4, dtype=object)
    geometries[:] = [shapely.box(10, -1, 25, 1), shapely.box(0, -5, 1, -4),  # the second hits nothing
                     shapely.box(20, -3, 45, 3), shapely.Point(30.0, 0.5).buffer(0.1)]
    for time_idx in (0, 2, 8, 40):
        each = obs.intersecting_each(time_idx, geometries)
        assert len(each) == len(geometries)
        for got, geometry in zip(each, geometries):
            assert got.tolist() == obs.intersecting(time_idx, geometry).tolist()
        assert each[1].size == 0 and each[0].size > 0


def test_generator_on_three_paths_matches_each_path_alone():
    # the leading-agent update measures all paths in one query; a path's proposals must come out
    # as they do when that path is unrolled by itself
    rows = [("lead", "vehicle", 30.0, 0.0, 0.0, 4.5, 1.9, 2.0), ("left", "vehicle", 22.0, 3.0, 0.0, 4.5, 1.9, 0.0),
            ("red", "vehicle", 40.0, -3.0, 0.0, 4.5, 1.9, -4.0)]
    paths = [STRAIGHT] + [PDMPath(np.column_stack([np.arange(201.0), np.full(201, o), np.zeros(201)]))
                          for o in (3.0, -3.0)]
    obs = ForecastObservation(_tracks(rows), EGO, (), {})
    together = ProposalGenerator(paths, np.asarray([5.0, 10.0]), obs)
    together.generate(EGO, 8.0, 20)
    for lateral, path in enumerate(paths):
        alone = ProposalGenerator([path], np.asarray([5.0, 10.0]), ForecastObservation(_tracks(rows), EGO, (), {}))
        alone.generate(EGO, 8.0, 20)
        sel = slice(2 * lateral, 2 * lateral + 2)
        assert np.array_equal(together.poses[sel, :21], alone.poses[:, :21])
        assert np.array_equal(together.leading[sel, :21], alone.leading[:, :21])
    assert (together.leading[:, 1:21, 0] < 190).any()  # someone was led (not only path ends)


def test_lead_speeds_at_once_are_the_speeds_one_token_at_a_time():
    # agents moving every way, static objects, a token held twice (the first one counts, as tuple.index)
    # and red lights (no speed written): the batched lookup the IDM uses against the one-token method
    rows = [(f"car{i}", "vehicle", 15.0 + 3.0 * i, 1.0 * (i % 3) - 1.0, 0.7 * i - 2.0, 4.5, 1.9, 1.5 * i - 3.0)
            for i in range(6)]
    rows += [("ped", "pedestrian", 20.0, 2.0, 1.2, 0.6, 0.6, 1.4), ("cone", "traffic_cone", 25.0, 0.0, 0.3, 0.5, 0.5, 0.0),
             ("car2", "vehicle", 50.0, 0.0, 2.5, 4.5, 1.9, 7.0)]
    connector = shapely.box(30.0, -2.0, 40.0, 2.0)
    obs = ForecastObservation(_tracks(rows), EGO, [(64001, True)], {"64001": connector})
    tokens = obs.tokens_at(2)
    assert any("red_light" in t for t in tokens) and tokens.count("car2") == 2
    rng = np.random.default_rng(3)
    positions = rng.integers(0, len(tokens), 200)
    headings = rng.uniform(-4.0, 4.0, 200)
    speeds, writes = obs.lead_speeds_mps(positions, headings)
    for p, h, s, w in zip(positions, headings, speeds, writes):
        token = tokens[p]
        assert w == ("red_light" not in token)
        assert s == (obs.lead_speed_mps(token, float(h)) if w else 0.0)
    assert writes.any() and (~writes).any() and (speeds != 0).any()
