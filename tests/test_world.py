"""The embedded world: NAVSIM-format output, determinism, sidecar manifest, every category."""

import csv
import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from navsafe.cli import build_app
from navsafe.data.loader import SceneLoader
from navsafe.data.scene_filter import read_scene_filter
from navsafe.world.filtering import SplitFilterRule, read_filter_table
from navsafe.world.generate import PRESETS, Preset, build_world, generate_world
from navsafe.world.scenarios import CATEGORY_CODES, CATEGORY_SCENARIOS, SCENARIOS

runner = CliRunner()
SMALL = Preset("test-small", test_logs_per_category=1, test_ordinary_logs=1, train_logs_per_category=0,
               train_ordinary_logs=1, camera_px=(96, 54), max_clip_s=14.0, max_log_weight=4.0)


def _tree_hashes(root: Path) -> dict[str, str]:
    """Every file's hash, except what records completion order (the filtering's journals, the
    metric-cache manifest); the results they lead to (filters, score tables) are compared."""
    def volatile(rel: Path) -> bool:
        return rel.parts[:2] == ("navsafe_world", "filter_runs") or rel.parts == ("metric_cache", "manifest.json")

    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and not volatile(p.relative_to(root))}


@pytest.fixture(scope="module")
def small_world(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("w") / "world"
    generate_world(root, SMALL, seed=5, workers=1)
    return root


TOP_UP = Preset("test-topup", test_logs_per_category=0, test_ordinary_logs=0, train_logs_per_category=0.1,
                train_ordinary_logs=2, camera_px=(96, 54), max_clip_s=14.0, train_category_tokens=1,
                test_category_tokens=1)


@pytest.fixture(scope="module")
def topped_up_world(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("topup") / "world"
    generate_world(root, TOP_UP, seed=5, workers=2)
    return root


def test_same_seed_gives_byte_identical_files_whatever_the_workers(topped_up_world: Path, small_world: Path,
                                                                   tmp_path: Path):
    """The topped-up world (planned clips, then rounds of top-up clips for navtrain and navtest,
    each round filtered: every stage of a generation) made on 2 workers, again on 1: byte for
    byte. Another seed gives other logs."""
    again = tmp_path / "again"
    generate_world(again, TOP_UP, seed=5, workers=1)
    a, b = _tree_hashes(topped_up_world), _tree_hashes(again)
    assert any(k.startswith("navsim_logs/") for k in a)
    only = sorted(a.keys() ^ b.keys())
    assert not only, f"{len(only)} files in one world only, first: {only[:10]}"
    changed = sorted(k for k in a if a[k] != b[k])
    assert not changed, f"{len(changed)} files differ, first: {changed[:10]}"
    other = tmp_path / "other"  # another seed: other logs (the filtering's outputs follow from them)
    generate_world(other, SMALL, seed=6, workers=1, split_filter=False)
    o, small = _tree_hashes(other), _tree_hashes(small_world)
    logs = [k for k in small if k.startswith("navsim_logs/") and k in o]
    assert logs and all(o[k] != small[k] for k in logs)


def test_a_networks_ground_scene_is_its_own_and_goes_with_it():
    """The sequential generation builds a world per stage in one process: a ground scene kept by
    ``id(net)`` drew a freed network's map on the next network given its id (another location)."""
    import gc

    from navsafe.world import generate as gen

    first = build_world(3)
    scenes = {loc: gen._ground_cache(net) for loc, net in first.networks.items()}
    assert all(gen._ground_cache(net) is scenes[loc] for loc, net in first.networks.items())  # built once
    held = len(gen._GROUND)
    del first
    gc.collect()
    assert len(gen._GROUND) == held - len(scenes)  # gone with its network
    second = build_world(3)
    for loc, net in second.networks.items():
        scene = gen._ground_cache(net)
        assert scene is not scenes[loc] and np.array_equal(scene._xy, scenes[loc]._xy)


def test_world_is_navsim_format_and_labelled(small_world: Path):
    assert json.loads((small_world / "SYNTHETIC.json").read_text())["synthetic"] is True
    sf = read_scene_filter(small_world / "scene_filters" / "navtest.yaml")
    loader = SceneLoader(small_world, "test", sf)
    assert len(loader) > 0
    scene = loader.load(loader.tokens()[0])
    assert scene.map_api.location == scene.metadata.map_name
    frames = loader.frame_dicts(loader.tokens()[0])
    assert set(frames[0]["cams"]) == {"CAM_F0", "CAM_L0", "CAM_L1", "CAM_L2", "CAM_R0", "CAM_R1", "CAM_R2", "CAM_B0"}
    assert (small_world / "sensor_blobs" / "test" / frames[0]["cams"]["CAM_F0"]["data_path"]).is_file()
    assert (small_world / "sensor_blobs" / "test" / frames[0]["lidar_path"]).is_file()
    # the driving command is one-hot, anns classes are NAVSIM's
    assert all(f["driving_command"].sum() == 1 for f in frames)
    names = {n for f in loader._log_frames[loader.log_of(loader.tokens()[0])] for n in f["anns"]["gt_names"]}
    assert names <= {"vehicle", "pedestrian", "bicycle", "traffic_cone", "barrier", "czone_sign", "generic_object"}


def test_track_tokens_are_stable_over_a_log(small_world: Path):
    loader = SceneLoader(small_world, "test")
    frames = loader._log_frames[loader.logs()[0].name]
    sizes: dict[str, set] = {}
    for f in frames:
        for tok, box in zip(f["anns"]["track_tokens"], f["anns"]["gt_boxes"]):
            sizes.setdefault(tok, set()).add(tuple(np.round(box[3:6], 6)))
    assert sizes and all(len(v) == 1 for v in sizes.values())  # one box size per track token


def test_manifest_covers_every_category_and_stays_out_of_agent_input(small_world: Path):
    manifest = json.loads((small_world / "navsafe_world" / "scenarios.json").read_text())
    test_cats = {r["category"] for r in manifest["logs"] if r["split"] == "test"}
    assert set(CATEGORY_CODES) <= test_cats
    rows = list(csv.DictReader((small_world / "navsafe_world" / "token_categories.csv").open()))
    assert {r["category"] for r in rows} >= set(CATEGORY_CODES)
    for r in manifest["logs"]:
        t0, t1 = r["event_window_s"]
        assert t0 <= t1  # (-1, -1): a place-defined event the clip never reached
    # nothing category-like in the log pickles agents' inputs come from
    text = b"".join(p.read_bytes() for p in (small_world / "navsim_logs").rglob("*.pkl"))
    for name in CATEGORY_CODES:
        assert name.encode() not in text


def test_every_category_generator_makes_a_scene_with_a_route(small_world: Path):
    world = build_world(0)
    for code in CATEGORY_SCENARIOS:
        spec = SCENARIOS[code]
        rng = np.random.default_rng(11)
        net = world.networks[spec.pick_location(rng)]
        setup = spec.setup(net, rng)
        assert setup.route_roadblock_ids, code
        assert setup.ego.is_ego and setup.ego.path.length_m > 50.0
        for _ in range(30):
            setup.sim.step()
        assert setup.ego.s_m > 0.0


def test_presets_are_ordered_by_size():
    assert PRESETS["tiny"].test_ordinary_logs < PRESETS["mini"].test_ordinary_logs < PRESETS["navtest"].test_ordinary_logs


def test_world_cli_generate_and_stats(tmp_path: Path):
    out = tmp_path / "w"
    result = runner.invoke(build_app(), ["world", "generate", "--preset", "tiny", "--out", str(out), "--seed", "2"])
    assert result.exit_code == 0, result.output
    assert "SYNTHETIC DATA" in result.output
    result = runner.invoke(build_app(), ["world", "stats", str(out)])
    assert result.exit_code == 0 and "ordinary" in result.output
    result = runner.invoke(build_app(), ["world", "generate", "--preset", "huge", "--out", str(out)])
    assert result.exit_code == 1 and "unknown preset" in result.output


# ------------------------------------------------------------------------- split filtering
def test_split_filter_rule_uses_navsims_thresholds_at_their_edges():
    rule = SplitFilterRule()
    assert rule.verdict(0.8, 0.7999) == (True, "kept")
    kept, reason = rule.verdict(0.8, 0.8)
    assert not kept and reason.startswith("trivial: constant velocity PDMS 0.800")
    kept, reason = rule.verdict(0.7999, 0.0)
    assert not kept and reason.startswith("human PDMS 0.800 < 0.8")
    kept, reason = rule.verdict(float("nan"), 0.0, human_error="no metric cache (not built)")
    assert not kept and "human not scored: no metric cache" in reason
    assert not rule.verdict(0.95, float("nan"), cv_error="agent raised")[0]


def test_filtered_splits_list_exactly_the_kept_tokens_with_reasons_for_the_rest(small_world: Path):
    table = read_filter_table(small_world)
    assert set(table.columns) >= {"token", "split", "category", "human_pdms", "constant_velocity_pdms", "kept", "reason"}
    for name, split in (("navtest", "test"), ("navtrain", "trainval")):
        part = table[table["split"] == name]
        every = SceneLoader(small_world, split, read_scene_filter(small_world / "scene_filters" / f"{name}_all.yaml"))
        assert sorted(part["token"]) == sorted(every.tokens())  # every candidate has a verdict
        kept = SceneLoader(small_world, split, read_scene_filter(small_world / "scene_filters" / f"{name}.yaml"))
        assert sorted(kept.tokens()) == sorted(part.loc[part["kept"], "token"])
        dropped = part[~part["kept"]]
        assert (dropped["reason"] != "kept").all() and dropped["reason"].str.len().gt(5).all()
        scored = part.dropna(subset=["human_pdms", "constant_velocity_pdms"])
        rule = SplitFilterRule()
        assert all(rule.verdict(h, c)[0] == k for h, c, k in
                   zip(scored["human_pdms"], scored["constant_velocity_pdms"], scored["kept"]))
    assert table["kept"].any() and (~table["kept"]).any()


def test_the_filtering_takes_known_scores_as_they_are_and_scores_the_rest(small_world: Path, tmp_path: Path):
    """The generation hands the filtering the top-up rounds' scores (``known``): a known token is
    not scored again (its made-up score is what the table says), every other is scored as before."""
    import shutil

    from navsafe.world.filtering import filter_world

    world = tmp_path / "world"  # the scoring reads no sensor data
    shutil.copytree(small_world, world, ignore=shutil.ignore_patterns("sensor_blobs"))
    journal = world / "navsafe_world" / "filter_runs" / "navtest.jsonl"
    first = json.loads(journal.read_text().splitlines()[0])["row"]
    shutil.rmtree(journal.parent)
    before = read_filter_table(small_world)
    assert first["human"]["pdms"] != 0.5
    made_up = {**first, "human": {**first["human"], "pdms": 0.5}}
    filter_world(world, categories=dict(zip(before["token"], before["category"])), known={first["token"]: made_up})
    after = read_filter_table(world)
    row = after[after["token"] == first["token"]].iloc[0]
    assert row["human_pdms"] == 0.5 and row["reason"].startswith("human PDMS 0.500 < 0.8") and not row["kept"]
    others = before["token"] != first["token"]
    assert after[others].reset_index(drop=True).equals(before[others].reset_index(drop=True))
    assert sum(1 for _ in journal.open()) == int((before["split"] == "navtest").sum())


def test_filter_scores_are_what_eval_gives_and_eval_reuses_the_worlds_caches(small_world: Path, tmp_path: Path):
    from navsafe.evaluate.run import EvalConfig, default_cache_dir, evaluate

    assert default_cache_dir(small_world, tmp_path / "run") == small_world / "metric_cache"
    res = evaluate(EvalConfig(agent="constant_velocity", data_root=str(small_world),
                              scene_filter=str(small_world / "scene_filters" / "navtest.yaml")), tmp_path / "cv")
    assert res.manifest["timing_s"]["metric_cache"] < 1.0 and res.manifest["metric_cache"] == str((small_world / "metric_cache").resolve())
    table = read_filter_table(small_world).set_index("token")
    for token, pdms in zip(res.results["token"], res.results["pdms"]):
        assert pdms == pytest.approx(table.loc[token, "constant_velocity_pdms"], abs=1e-6)
        assert pdms < 0.8  # kept tokens are not trivial


def test_event_window_by_place():
    from navsafe.world.generate import _window_by_place

    assert _window_by_place([0.0, 5.0, 10.0, 15.0, 20.0, 25.0], (8.0, 21.0)) == (1.0, 2.0)
    assert _window_by_place([0.0, 5.0], (8.0, 21.0)) == (-1.0, -1.0)
    # ending at the first (near) standstill inside the span: below NEAR_STANDSTILL_MPS
    assert _window_by_place([0.0, 9.0, 12.0, 12.1, 16.0], (8.0, 21.0), [5.0, 4.0, 1.0, 0.1, 3.0]) == (0.5, 1.0)
    assert _window_by_place([0.0, 9.0, 12.0, 12.1, 16.0], (8.0, 21.0), [5.0, 4.0, 1.6, 0.1, 3.0]) == (0.5, 1.5)


def test_ego_status_dynamics_look_only_back():
    from navsafe.world.generate import instantaneous_dynamics

    track = np.array([[10.0, 0.0], [10.0, 0.0], [9.7, 0.01], [9.1, 0.03], [9.1, 0.03]])
    accel, yaw = instantaneous_dynamics(track)
    assert np.allclose(accel, [0.0, 0.0, -3.0, -6.0, 0.0]) and np.allclose(yaw, [0.0, 0.0, 0.1, 0.2, 0.0])
    # what a frame says never depends on what comes after it
    changed = track.copy()
    changed[4] = [5.0, 0.5]
    assert np.array_equal(instantaneous_dynamics(changed)[0][:4], accel[:4])


def test_reaction_onset_is_the_first_braking_once_the_cause_is_there():
    from navsafe.world.generate import REACTION_BRAKE_MPS2, reaction_onset_s

    a = np.zeros(60)
    a[10:15] = -1.0  # braking before the cause: not a reaction to it
    a[32:40] = -(REACTION_BRAKE_MPS2 + 0.1)
    assert reaction_onset_s(a, 2.0) == pytest.approx(3.2)
    assert reaction_onset_s(a, 1.2) == pytest.approx(1.2)  # braking when the cause appears: at once
    a[32:40] = -REACTION_BRAKE_MPS2  # easing off at the threshold is not braking
    assert reaction_onset_s(a, 2.0) == math.inf
    assert reaction_onset_s(a, 1.2, reacts=False) == math.inf and reaction_onset_s(a, -1.0) == math.inf
    # slowing as the road asks (a turn the route takes) is no reaction; braking beyond it is
    a[32:40] = -2.0
    road = np.zeros(60)
    road[30:40] = -1.8
    assert reaction_onset_s(a, 2.0, road_accel10=road) == math.inf
    road[36:40] = -1.0
    assert reaction_onset_s(a, 2.0, road_accel10=road) == pytest.approx(3.6)
    assert reaction_onset_s(a, 2.0) == pytest.approx(3.2)  # without the road's demand, all braking counts


def _lone_ego(code: str, seed: int, reaction_s: float, speed_mps: float = 10.0):
    """A category clip's simulation with every other actor removed and no holds: ``(sim, ego, rng)``,
    the ego at ``speed_mps`` (also its desired speed) with reaction time ``reaction_s``."""
    world = build_world(0)
    spec = SCENARIOS[code]
    rng = np.random.default_rng(seed)
    setup = spec.setup(world.networks[spec.pick_location(rng)], rng)
    sim, ego = setup.sim, setup.ego
    for actor in sim.actors:
        actor.active = actor is ego
    ego.speed_mps, ego.params.desired_speed_mps = speed_mps, speed_mps
    ego.params.reaction_time_s = reaction_s
    ego.holds = []
    return sim, ego, rng


@pytest.mark.parametrize("reaction_s", [0.0, 1.0])
def test_the_driver_acts_on_a_sudden_stop_after_its_reaction_time(reaction_s: float):
    from navsafe.world.traffic import Hold

    sim, ego, _ = _lone_ego("YLD", 3, reaction_s)
    ego.holds = [Hold(ego.s_m + 0.5 * ego.size_m[0] + 25.0, lambda sim_, me: sim_.t_s >= 1.0 - 1e-9, sudden=True)]
    first_brake = None
    for _ in range(40):
        v = ego.speed_mps
        sim.step()
        if first_brake is None and ego.speed_mps < v - 0.1 * 1.0:
            first_brake = round(sim.t_s - 0.1, 1)
    assert first_brake == pytest.approx(1.0 + reaction_s)


def _where_a_parked_car_changes_the_ego_speed(reaction_s: float, steps: int, speed_mps: float = 10.0,
                                             sight_m: float = math.inf) -> np.ndarray:
    """The 0.1 s steps at which a lone ego's speed differs with a car stopped 90 m ahead in its
    lane from the same clip without it."""
    from navsafe.world.scenarios.common import vehicle

    def run(with_car: bool) -> np.ndarray:
        sim, ego, rng = _lone_ego("OTLC", 5, reaction_s, speed_mps=speed_mps)
        ego.params.visibility_m = sight_m
        if with_car:
            car = vehicle(sim, sim.net, ego.path.edge_ids, ego.s_m + 90.0, rng, "parked", path=ego.path, speed0=0.0)
            car.stopped_forever = True
        speeds = []
        for _ in range(steps):
            sim.step()
            speeds.append(ego.speed_mps)
        return np.array(speeds)

    return np.flatnonzero(np.abs(run(True) - run(False)) > 1e-9)


@pytest.mark.parametrize("reaction_s", [0.0, 1.0])
def test_the_ego_notices_a_stopped_car_coming_into_view_after_its_reaction_time(reaction_s: float):
    """A car stands 90 m ahead, beyond the ego's look-ahead (50 m at 10 m/s): it comes into the
    path ahead at about 4 s; the ego's speed departs from the empty road's at once without a
    reaction time, ``reaction_s`` later with one."""
    differs = _where_a_parked_car_changes_the_ego_speed(reaction_s, steps=70)
    assert differs.size
    t_depart = 0.1 * differs[0]
    t_seen = (90.0 - 50.0 - 0.5 * 4.7 - 0.5 * 4.7) / 10.0  # gap within the 50 m look-ahead (about)
    assert t_seen - 0.6 + reaction_s <= t_depart <= t_seen + 0.6 + reaction_s, t_depart


def _follow_a_braking_lead(reaction_s: float, lead_brakes: bool) -> tuple[np.ndarray, float | None]:
    """The ego at 10 m/s, 45 m behind a lead at 10 m/s that (if ``lead_brakes``) stops for a point
    from t = 1 s; returns the ego's speed at every 0.1 s step and when the lead began to brake."""
    from navsafe.world.scenarios.common import vehicle
    from navsafe.world.traffic import Hold

    sim, ego, rng = _lone_ego("OTLC", 5, reaction_s)
    ego.params.headway_s = 1.2
    lead = vehicle(sim, sim.net, ego.path.edge_ids, ego.s_m + 0.5 * ego.size_m[0] + 47.0, rng, "lead",
                   path=ego.path, speed0=10.0)
    lead.params.desired_speed_mps = 10.0
    if lead_brakes:
        lead.holds = [Hold(lead.s_m + 0.5 * lead.size_m[0] + 30.0, lambda sim_, me: sim_.t_s >= 1.0 - 1e-9)]
    speeds, lead_brake = [], None
    for _ in range(60):
        v_lead = lead.speed_mps
        sim.step()
        speeds.append(ego.speed_mps)
        if lead_brake is None and lead.speed_mps < v_lead - 0.05:
            lead_brake = round(sim.t_s - 0.1, 1)
    return np.array(speeds), lead_brake


@pytest.mark.parametrize("reaction_s", [0.0, 1.0])
def test_the_ego_notices_the_car_ahead_slowing_after_its_reaction_time(reaction_s: float):
    """Beside the same clip with a lead that keeps its speed, the ego's speed departs at once
    without a reaction time, and only ``reaction_s`` after the lead began to brake with one."""
    free, _ = _follow_a_braking_lead(reaction_s, lead_brakes=False)
    braked, t_brake = _follow_a_braking_lead(reaction_s, lead_brakes=True)
    assert t_brake is not None
    differs = np.flatnonzero(np.abs(braked - free) > 1e-9)
    assert differs.size
    t_depart = round(0.1 * differs[0], 1)  # speeds[k] is the speed after step k (at 0.1 (k + 1) s)
    assert t_brake + reaction_s - 0.1 <= t_depart <= t_brake + reaction_s + 0.2, (t_brake, t_depart)


def test_validation_logs_are_every_tenth_of_each_kind():
    from navsafe.world.generate import validation_logs

    recs = [{"split": "trainval", "log_name": f"o{i:03d}", "category": "ordinary"} for i in range(40)]
    recs += [{"split": "trainval", "log_name": f"c{i:03d}", "category": "YLD"} for i in range(20)]
    recs += [{"split": "test", "log_name": f"t{i:03d}", "category": "ordinary"} for i in range(30)]
    val = validation_logs(recs)
    assert val == {"o009", "o019", "o029", "o039", "c009", "c019"}


def test_validation_by_kept_tokens_takes_a_tenth_of_the_category_tokens_and_keeps_each_floor():
    from navsafe.world.generate import validation_logs

    recs = [{"split": "trainval", "log_name": f"o{i:03d}", "category": "ordinary"} for i in range(40)]
    kept = {"a0": 21, "b0": 3, "b1": 4, "b2": 5, "c0": 2, "c1": 2, "c2": 2, "c3": 2, "d0": 0, "d1": 6}
    recs += [{"split": "trainval", "log_name": n, "category": n[0].upper()} for n in kept]
    val = validation_logs(recs, kept, navtrain_tokens=6)
    assert {"o009", "o019", "o029", "o039"} <= val
    held = {n for n in val if not n.startswith("o")}
    # a tenth of the 47 kept category tokens: 4-5, from the categories that can spare them
    assert 3 <= sum(kept[n] for n in held) <= 7, held
    per_cat = {c: sum(k for n, k in kept.items() if n[0] == c and n not in held) for c in "abcd"}
    # A (one log) and D (6: at the floor) keep all theirs; no log that kept nothing is held out
    assert per_cat["a"] == 21 and per_cat["d"] == 6 and "d0" not in held
    assert all(per_cat[c] >= 6 for c in "bc")
    # nothing to spare: nothing held out
    assert validation_logs(recs, kept, navtrain_tokens=50) == {"o009", "o019", "o029", "o039"}
    # without kept counts, every 10th category log (the rule for unfiltered worlds)
    assert len(validation_logs(recs) - {"o009", "o019", "o029", "o039"}) == 1


def test_a_cause_that_arises_labels_from_one_reaction_time_before_the_reaction():
    from navsafe.world.generate import token_labels

    rec = {"category": "Yielding", "event_window_s": (1.0, 10.0), "reaction_s": 6.0,
           "tokens": [f"t{k}" for k in range(24)], "token_times_s": [0.5 * k for k in range(24)]}
    labelled = [tok for tok, cat, _ in token_labels(rec) if cat != "ordinary"]
    assert labelled == [f"t{k}" for k in range(2, 12)]  # the window's frames before the reaction
    rec["cause_s"] = 6.0 - 1.2  # the driver's reaction time before its reaction
    labelled = [tok for tok, cat, _ in token_labels(rec) if cat != "ordinary"]
    assert labelled == ["t10", "t11"]
    in_window = [tok for tok, _, inside in token_labels(rec) if inside]
    assert in_window == [f"t{k}" for k in range(2, 21)]  # the window itself is unchanged
    rec["cause_s"] = 0.0  # never before the window
    assert sum(cat != "ordinary" for _, cat, _ in token_labels(rec)) == 10


def test_train_categories_are_topped_up_by_kept_tokens(topped_up_world: Path, tmp_path: Path):
    import pandas as pd

    manifest = json.loads((topped_up_world / "navsafe_world" / "scenarios.json").read_text())
    info = manifest["train_top_up"]
    assert info["navtrain_tokens"] == 1 and info["target_tokens"] == 2
    logs = [r for r in manifest["logs"] if r["split"] == "trainval"]
    # the planned clips (0.1 x weight per category, at least one; the ordinary ones) come first
    from navsafe.world.generate import plan_jobs

    n_planned = sum(1 for split, *_ in plan_jobs(TOP_UP, 5) if split == "trainval")
    planned = {r["log_name"] for r in logs if int(r["log_name"][-5:]) < n_planned}
    assert len(planned) == n_planned
    added = [r for r in logs if r["log_name"] not in planned]
    assert info["rounds"] and added and all(r["category"] != "ordinary" for r in added)
    assert len(added) == sum(sum(rd["clips_added"].values()) for rd in info["rounds"])
    # every category short before a round got its clips in that round, no other did
    for rd in info["rounds"]:
        assert set(rd["clips_added"]) == {c for c, n in rd["kept_before"].items() if n < info["target_tokens"]}
    tc = pd.read_csv(topped_up_world / "navsafe_world" / "token_categories.csv")
    sf = read_filter_table(topped_up_world)
    kept = sf[sf["kept"]].merge(tc[["token", "category", "scene_split"]], on="token", suffixes=("_filter", ""))
    counts = kept[(kept["category"] != "ordinary") & (kept["scene_split"] != "navtest")].groupby("category").size()
    # the top-up's own count of kept tokens is what the world's filter kept
    assert {c: int(counts.get(c, 0)) for c in info["kept"]} == info["kept"]
    in_navtrain = kept[(kept["category"] != "ordinary") & (kept["scene_split"] == "navtrain")].groupby("category").size()
    for cat in CATEGORY_CODES:
        if cat not in info["short"]:
            assert in_navtrain.get(cat, 0) >= info["navtrain_tokens"], cat
    # navtest likewise: every category with no test clip planned gets them until one token is kept
    info = manifest["test_top_up"]
    assert info["target_tokens"] == 1 and info["rounds"]
    test_logs = [r for r in manifest["logs"] if r["split"] == "test"]
    assert len(test_logs) == sum(sum(rd["clips_added"].values()) for rd in info["rounds"])
    assert set(info["rounds"][0]["clips_added"]) == set(CATEGORY_CODES)  # nothing was planned
    for rd in info["rounds"]:
        assert set(rd["clips_added"]) == {c for c, n in rd["kept_before"].items() if n < info["target_tokens"]}
    in_navtest = kept[(kept["category"] != "ordinary") & (kept["scene_split"] == "navtest")].groupby("category").size()
    assert {c: int(in_navtest.get(c, 0)) for c in info["kept"]} == info["kept"]
    for cat in CATEGORY_CODES:
        if cat not in info["short"]:
            assert in_navtest.get(cat, 0) >= 1, cat
    # (the same world made sequentially is byte for byte this one: the workers test above)


def test_category_tokens_come_before_the_reaction_and_the_splits_nest(small_world: Path):
    manifest = json.loads((small_world / "navsafe_world" / "scenarios.json").read_text())
    logs = {r["log_name"]: r for r in manifest["logs"]}
    rows = list(csv.DictReader((small_world / "navsafe_world" / "token_categories.csv").open()))
    labelled = [r for r in rows if r["category"] != "ordinary"]
    assert labelled
    by_log: dict[str, list[dict]] = {}
    for r in labelled:
        by_log.setdefault(r["log_name"], []).append(r)
    for log_name, toks in by_log.items():
        rec = logs[log_name]
        t0 = max(rec["event_window_s"][0], rec["cause_s"])  # the window's start, or when the cause arose
        times = dict(zip(rec["tokens"], rec["token_times_s"]))
        for r in toks:
            t = times[r["token"]]
            assert t0 <= t < rec["reaction_s"] and float(r["since_cause_s"]) == pytest.approx(t - t0, abs=0.05)
    # a cause that arises: labelled from one reaction time of the driver before the reaction
    arising = [r for r in logs.values() if CATEGORY_CODES.get(r["category"]) in ("YLD", "YLLT", "UNPL", "BWTH")
               and math.isfinite(r["reaction_s"])]
    assert arising
    for rec in arising:
        lead = rec["reaction_s"] - rec["cause_s"]
        assert 0.7 - 1e-9 <= lead <= 1.5 + 1e-9 or rec["cause_s"] == rec["event_window_s"][0], rec["log_name"]
    others = [r for r in logs.values() if CATEGORY_CODES.get(r["category"]) in ("EXR", "ENR", "RDBT")]
    assert others and all(r["cause_s"] == r["event_window_s"][0] for r in others)
    # a cause in view from the start: labelled from when it is within the scoring horizon (or never)
    in_view = [r for r in logs.values() if CATEGORY_CODES.get(r["category"]) in ("OTLC", "NLA", "UNTS")]
    assert in_view and all(r["cause_s"] >= r["event_window_s"][0] for r in in_view)
    assert any(r["cause_s"] > r["event_window_s"][0] for r in in_view)
    # navsafe.yaml: the navtest tokens with a category; navval and navtrain never share a log
    navtest = read_scene_filter(small_world / "scene_filters" / "navtest.yaml")
    navsafe = read_scene_filter(small_world / "scene_filters" / "navsafe.yaml")
    cats = {r["token"]: r["category"] for r in rows}
    assert set(navsafe.tokens) == {t for t in navtest.tokens if cats[t] != "ordinary"}
    splits = {r["log_name"]: r["scene_split"] for r in rows}
    assert {s for s in splits.values()} <= {"navtest", "navtrain", "navval"}


def test_every_scenario_module_registers_its_generators():
    import pkgutil

    import navsafe.world.scenarios as pkg

    modules = {m.name for m in pkgutil.iter_modules(pkg.__path__)} - {"common", "right_of_way"}
    assert len(modules) == 11  # ten categories and ordinary driving, one file each
    assert len(CATEGORY_SCENARIOS) == 10 and len(set(CATEGORY_CODES.values())) == 10
    assert {s.category for s in SCENARIOS.values()} == set(CATEGORY_CODES) | {"ordinary"}


# --------------------------------------------------------------- sites and scenario geometry
def _drivable(small_world: Path, location: str, xy_local: np.ndarray, origin) -> np.ndarray:
    from navsafe.data.map_api import MapLayer, load_map

    m = load_map(small_world / "maps", location)
    pts = np.asarray(xy_local, float) + np.asarray(origin)
    return np.any([m.is_in_layer_xy(pts, layer) for layer in
                   (MapLayer.ROADBLOCK, MapLayer.INTERSECTION, MapLayer.CARPARK_AREA)], axis=0)


def test_t_junction_stem_cannot_go_straight_and_beyond_the_box_is_off_road(small_world: Path):
    from navsafe.world.generate import LOCATIONS

    world = build_world(5)  # the seed small_world was written with
    location = "us-ma-boston"
    net = world.networks[location]
    site = next(s for s in net.sites if s.name == "t_junction")
    assert sorted(site.info["inbound"]) == [0, 1, 2]
    turns = {arm: {net.edges[c].turn for lane in lanes for c in net.edges[lane].successors}
             for arm, lanes in site.info["inbound"].items()}
    assert turns[1] == {"left", "right"} and turns[0] == {"straight", "right"} and turns[2] == {"straight", "left"}
    # straight on from the stem, just past the box, there is no road
    stem_lane = net.edges[site.info["inbound"][1][0]]
    heading = stem_lane.heading[-1]
    ahead = stem_lane.xy[-1] + np.outer([2 * site.info["r0"] + 6.0], [math.cos(heading), math.sin(heading)])
    inside_box = stem_lane.xy[-1] + np.outer([site.info["r0"]], [math.cos(heading), math.sin(heading)])
    flags = _drivable(small_world, location, np.vstack([inside_box, ahead]), LOCATIONS[location]["origin"])
    assert flags.tolist() == [True, False]


def test_winding_road_curves_stay_within_the_radius_range():
    from navsafe.world.network import integrate_curvature, winding_profile

    kappa = winding_profile(np.random.default_rng(3), 900.0)
    assert len(kappa) == 901
    radii = 1.0 / np.abs(kappa[np.abs(kappa) > 1e-9])
    assert radii.min() >= 45.0 - 1e-9 and (np.abs(kappa) > 1 / 170).mean() > 0.3  # curvy, never tighter than 45 m
    x, y, h = integrate_curvature((0.0, 0.0), 0.0, kappa)
    steps = np.hypot(np.diff(x), np.diff(y))
    assert np.allclose(steps, 1.0, atol=1e-3)  # unit steps along the curve
    assert np.allclose(np.diff(h), kappa[:-1])


def test_a_winding_road_that_would_cross_itself_is_drawn_again():
    """Seed 35's first draw curls back over itself (a lane ring that crosses itself became a
    3-part MultiPolygon on the world of seed 2422, and its tokens' caches failed): drawn again;
    a clear first draw (seed 3) is kept as it is, so worlds without such roads do not change."""
    from navsafe.world.network import clear_winding_profile, road_overlaps_itself, winding_profile

    start, width = (2200.0, -1800.0), 3.2
    rng = np.random.default_rng(35)
    heading = float(rng.uniform(-0.5, 0.5))
    first = winding_profile(rng, 900.0)
    assert road_overlaps_itself(start, heading, first, width)
    rng = np.random.default_rng(35)
    assert float(rng.uniform(-0.5, 0.5)) == heading
    kept = clear_winding_profile(rng, start, heading, 900.0, width)
    assert not road_overlaps_itself(start, heading, kept, width) and len(kept) == len(first)
    assert not np.array_equal(kept, first)
    # a hairpin (half a turn over 10 m: legs 6.4 m apart) overlaps with lanes 3.5 m wide, not 1 m
    u_turn = np.concatenate([np.zeros(50), np.full(10, np.pi / 10), np.zeros(50)])
    assert road_overlaps_itself((0.0, 0.0), 0.0, u_turn, 3.5) and not road_overlaps_itself((0.0, 0.0), 0.0, u_turn, 1.0)
    clear = winding_profile(np.random.default_rng(3), 900.0)
    assert np.array_equal(clear_winding_profile(np.random.default_rng(3), start, 0.0, 900.0, width), clear)


def _path_clearance_m(setup, kinds: tuple[str, ...]) -> float:
    """Smallest gap between the ego's box swept along its path and the boxes of static objects."""
    import shapely

    from navsafe.pdms.footprint import box_corners

    ego = setup.ego
    s = np.arange(ego.s_m, ego.path.length_m, 0.5)
    poses = ego.path.pose(s)
    ego_boxes = shapely.polygons(box_corners(poses[:, :2], poses[:, 2], np.full(len(s), ego.size_m[0]),
                                             np.full(len(s), ego.size_m[1])))
    gaps = []
    for a in setup.sim.actors:
        if a.fixed_pose is None or a.kind not in kinds:
            continue
        p = a.fixed_pose
        obj = shapely.polygons(box_corners(np.asarray(p[:2])[None], np.array([p[2]]), np.array([a.size_m[0]]),
                                           np.array([a.size_m[1]])))[0]
        gaps.append(float(shapely.distance(ego_boxes, obj).min()))
    return min(gaps)


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_no_lane_area_path_swerves_clear_of_what_stands_in_the_aisle(seed: int):
    world = build_world(0)
    rng = np.random.default_rng(seed)
    spec = SCENARIOS["NLA"]
    setup = spec.setup(world.networks[spec.pick_location(rng)], rng)
    # the human's line keeps clear of every parked car, van and trolley ...
    assert _path_clearance_m(setup, ("vehicle", "generic_object")) > 0.3
    # ... while the straight line along the aisle runs into one of them
    straight = setup.ego.path.xy[[0, -1]]
    assert np.hypot(*(straight[1] - straight[0])) > 100.0
    lateral = setup.ego.path.xy - setup.ego.path.xy[0]
    assert np.abs(lateral @ np.array([-(straight[1] - straight[0])[1], (straight[1] - straight[0])[0]])
                  / np.hypot(*(straight[1] - straight[0]))).max() > 0.8
    # the reaction is the first swerve: the line runs straight until that arc length, then leaves it
    path, swerve = setup.ego.path, setup.reaction_path_s_m
    assert swerve is not None and 10.0 < swerve < 40.0
    along = (path.xy[1] - path.xy[0]) / np.hypot(*(path.xy[1] - path.xy[0]))
    off = np.abs((path.xy - path.xy[0]) @ np.array([-along[1], along[0]]))
    assert off[path.s <= swerve].max() < 1e-6 and off[path.s <= swerve + 6.0].max() > 1e-3


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5, 6])
def test_road_works_block_the_route_lane_but_not_the_drivers_line(seed: int):
    world = build_world(0)
    rng = np.random.default_rng(seed)
    spec = SCENARIOS["UNTS"]
    setup = spec.setup(world.networks[spec.pick_location(rng)], rng)
    kinds = ("vehicle", "traffic_cone", "barrier", "pedestrian")
    if setup.notes["variant"] != "flagger":  # the flagger steps aside; the driver waits for that
        assert _path_clearance_m(setup, kinds) > 0.25
    lane = setup.sim.net.edges[setup.ego.path.edge_ids[0]]
    spots = [a.fixed_pose[:2] for a in setup.sim.actors
             if a.kind in ("vehicle", "traffic_cone", "barrier") and a.fixed_pose is not None]
    spots += [a.walk[0] for a in setup.sim.actors if a.track_token.startswith("worker")]  # the flagger's spot
    assert min(float(np.hypot(*(lane.xy - xy).T).min()) for xy in spots) < 1.0  # something stands in the route's lane


def test_overtaking_route_stays_in_the_lane_the_driver_leaves():
    world = build_world(0)
    rng = np.random.default_rng(9)
    spec = SCENARIOS["OTLC"]
    setup = spec.setup(world.networks[spec.pick_location(rng)], rng)
    net = setup.sim.net
    lane = net.edges[setup.ego.path.edge_ids[0]]
    assert setup.route_roadblock_ids == [lane.roadblock_id]
    offsets = np.hypot(*(setup.ego.path.xy[:, None, :] - lane.xy[None, ::5, :]).T).min(axis=1)
    assert offsets.max() > 0.8 * net.params["lane_width_m"]  # it pulls out into the next lane


def test_human_trajectory_from_poses_equals_the_human_agent(small_world):
    """The filtering reads the human's future straight from the log's ego poses; it must be what
    the human agent returns from the full scene, bit for bit."""
    from navsafe.agents import load_agent
    from navsafe.data.loader import SceneLoader

    loader = SceneLoader(small_world, "test")
    human = load_agent("human")
    tokens = loader.tokens()
    assert tokens
    for token in tokens[:: max(1, len(tokens) // 25)]:
        fast = loader.human_trajectory(token)
        full = human.compute_trajectory(loader.agent_input(token), loader.load(token))
        assert fast.poses.tobytes() == full.poses.tobytes() and fast.sampling == full.sampling


def test_event_window_by_sight():
    from navsafe.world.generate import _window_by_sight

    def snap(ego_x: float, speed: float, car_x: float | None) -> dict:
        actors = [] if car_x is None else [{"box": np.array([car_x, 0.0, 0.8, 4.0, 1.9, 1.6, 0.0]), "track": "car"}]
        return {"ego": np.array([ego_x, 0.0, 0.0, speed]), "actors": actors}

    # gap = centre distance - (4 + 4) / 2: none, 56, 46, 36, 26, 26 (within 40 m from frame 3, t = 1.5 s)
    samples = [snap(0.0, 10.0, None), snap(0.0, 10.0, 60.0), snap(10.0, 10.0, 60.0), snap(20.0, 10.0, 60.0),
               snap(30.0, 1.0, 60.0), snap(30.0, 0.0, 60.0)]
    assert _window_by_sight(samples, "car", 40.0, ego_length_m=4.0) == (1.5, 2.0)  # ends at the standstill
    assert _window_by_sight(samples[:4], "car", 40.0, ego_length_m=4.0) == (1.5, 1.5)  # or the clip's end
    assert _window_by_sight(samples, "car", 20.0, ego_length_m=4.0) == (-1.0, -1.0)
    assert _window_by_sight(samples, "other", 40.0, ego_length_m=4.0) == (-1.0, -1.0)


@pytest.mark.parametrize("sight_m", [math.inf, 35.0])
def test_the_ego_sees_a_stopped_car_only_within_its_visibility(sight_m: float):
    """A car stands 90 m ahead: with unlimited sight the ego slows for it from the 50 m look-ahead
    on (after its reaction time), in fog of 35 m visibility only once it is within 35 m."""
    differs = _where_a_parked_car_changes_the_ego_speed(1.0, steps=120, speed_mps=8.0, sight_m=sight_m)
    assert differs.size
    look_m = 40.0 if math.isinf(sight_m) else sight_m  # max(40, 5 v) at 8 m/s
    t_seen = (90.0 - look_m - 4.7) / 8.0
    assert t_seen + 1.0 - 0.6 <= 0.1 * differs[0] <= t_seen + 1.0 + 0.6, 0.1 * differs[0]


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5])
def test_bad_weather_hides_a_hazard_that_the_human_stops_for_in_time(seed: int):
    """Bad weather: a stopped or crawling car in the ego's lane, visible from the weather's
    visibility on; the human drives slow enough for it to stop without hitting it, and labels
    begin when it comes within sight, at least four key frames into the clip."""
    from navsafe.world.generate import KEYFRAME_EVERY, _snapshot, _window_by_sight
    from navsafe.world.scenarios.bad_weather import visibility_m

    world = build_world(0)
    rng = np.random.default_rng(seed)
    spec = SCENARIOS["BWTH"]
    setup = spec.setup(world.networks[spec.pick_location(rng)], rng)
    sim, ego = setup.sim, setup.ego
    track, sight = setup.event_visible
    assert sight == pytest.approx(visibility_m(setup.weather)) and 15.0 < sight < 75.0
    assert ego.params.visibility_m == sight and setup.weather["visibility_m"] == pytest.approx(sight, abs=0.05)
    hazard = next(a for a in sim.actors if a.track_token == track)
    assert hazard.path is ego.path and hazard.s_m > ego.s_m  # ahead in the ego's lane
    samples, min_gap = [], math.inf
    for step in range(int(setup.max_duration_s / 0.1)):
        if step % KEYFRAME_EVERY == 0:
            samples.append(_snapshot(sim))
        sim.step()
        p, q = ego.pose(), hazard.pose()
        min_gap = min(min_gap, float(np.hypot(p[0] - q[0], p[1] - q[1])) - 0.5 * (ego.size_m[0] + hazard.size_m[0]))
    t0, _ = _window_by_sight(samples, track, sight, ego.size_m[0])
    assert t0 >= 2.0
    assert min_gap > 0.5  # stopped (or following) behind it, no collision


def test_path_pose_of_one_arc_length_has_the_bits_of_the_array_path():
    from navsafe.world.traffic import Path

    rng = np.random.default_rng(0)
    xy = np.cumsum(rng.normal(size=(50, 2)), axis=0)
    xy[10] = xy[9]  # a segment of zero length
    path = Path(xy, ["a"], np.array([0.0]))
    arcs = [*rng.uniform(-5.0, path.length_m + 5.0, 300), *path.s, 0, path.length_m]
    for s in arcs:
        for lateral in (0.0, 0.3, -1.2):
            assert np.array_equal(path.pose(float(s), lateral), path.pose(np.array(s), np.array(lateral)))


def test_second_stage_scenes_are_the_human_shifted_and_two_stage_eval_runs(small_world: Path, tmp_path: Path):
    """`navsafe world second-stage`: synthetic logs whose ego is the logged human shifted by each offset 4 s
    later, with the world's traffic; `navsafe eval --two-stage` scores both stages and aggregates."""
    import dataclasses
    import shutil

    from navsafe.data.logs import read_log
    from navsafe.data.scene_filter import write_scene_filter
    from navsafe.data.two_stage import is_synthetic_token, read_two_stage
    from navsafe.geometry import global_to_ego

    world = tmp_path / "w"
    shutil.copytree(small_world, world)
    navtest = read_scene_filter(world / "scene_filters" / "navtest.yaml")
    few = dataclasses.replace(navtest, tokens=tuple(navtest.tokens[::10][:6]))  # six first stages, from several logs
    write_scene_filter(world / "scene_filters" / "navtest_few.yaml", few)
    result = runner.invoke(build_app(), ["world", "second-stage", "--world", str(world), "--filter",
                                         str(world / "scene_filters" / "navtest_few.yaml"), "--offsets", "0:0,0:1,2:0"])
    assert result.exit_code == 0, result.output
    two = read_two_stage(world / "scene_filters" / "navtest_few_two_stage.yaml")
    assert 0 < len(two.mapping) <= 6 and all(is_synthetic_token(t) for t in two.second_stage_tokens)
    now, prev, pairs = two.mapping[0]
    assert len(pairs) == 3
    tokens = {str(f["token"]): (p.stem, i) for p in (world / "navsim_logs" / "test").glob("*.pkl")
              for i, f in enumerate(read_log(p))}
    log, k = tokens[now]
    orig = read_log(world / "navsim_logs" / "test" / f"{log}.pkl")
    human = np.array([*orig[k + 8]["ego2global_translation"][:2], 0.0])
    for (syn_now, _), (dlon, dlat) in zip(pairs, ((0, 0), (0, 1), (2, 0)), strict=True):
        syn_log = world / "navsim_logs" / "synthetic" / f"{log}.s2-{now}-lon{dlon:g}-lat{dlat:g}.pkl"
        frames = read_log(syn_log)
        assert str(frames[4]["token"]) == syn_now and frames[4]["timestamp"] == orig[k + 8]["timestamp"]
        pose = np.array([*frames[4]["ego2global_translation"][:2], 0.0])
        from navsafe.data.loader import ego_status_from_frame

        heading = ego_status_from_frame(orig[k + 8]).ego_pose[2]
        local = global_to_ego(pose[None], np.array([human[0], human[1], heading]))[0]
        np.testing.assert_allclose(local[:2], [dlon, dlat], atol=1e-6)  # the shifted human, in its frame
        assert set(frames[4]["anns"]["track_tokens"]) <= {t for f in orig for t in f["anns"]["track_tokens"]}
    out = tmp_path / "two"
    result = runner.invoke(build_app(), ["eval", "--agent", "constant_velocity", "--data-root", str(world),
                                         "--two-stage", str(two.path), "--out", str(out), "--json", "--backend",
                                         "sequential"])
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "two_stage_summary.json").read_text())
    assert summary["n_mappings"] == len(two.mapping) and summary["synthetic"] is True
    for stage in ("combined", "stage_one", "stage_two"):
        assert 0.0 <= summary[stage]["score"] <= 1.0
    assert (out / "stage_two" / "results.parquet").is_file()
    bad = runner.invoke(build_app(), ["world", "second-stage", "--world", str(world), "--offsets", "0:x"])
    assert bad.exit_code != 0 and "--offsets" in bad.output


def test_a_cause_in_view_labels_from_when_it_is_within_the_scoring_horizon():
    import numpy as np

    from navsafe.world.generate import CAUSE_HORIZON_S, cause_in_horizon_s

    # the ego drives at 10 m/s along x towards a parked car whose centre is at x = 100 m (gap from
    # the ego's front: 100 - x - (4.6 + 4.6) / 2); it is within reach once that gap is <= 40 m
    def snap(x, v_other=0.0):
        return {"ego": np.array([x, 0.0, 0.0, 10.0]),
                "actors": [{"track": "car", "box": np.array([100.0, 0.0, 0.8, 4.6, 1.9, 1.6, 0.0]),
                            "vel": np.array([v_other, 0.0])},
                           {"track": "other", "box": np.array([x + 6.0, 0.0, 0.8, 4.6, 1.9, 1.6, 0.0]),
                            "vel": np.zeros(2)}]}

    samples = [snap(5.0 * k) for k in range(20)]  # key frames 0.5 s apart
    # gap <= 40 m from x >= 55.4 m: key frame 12 (x = 60 m), t = 6.0 s; "other" is not the cause
    assert cause_in_horizon_s(samples, ("car",), 0.0, 4.6) == 6.0
    assert CAUSE_HORIZON_S == 4.0
    assert cause_in_horizon_s(samples, ("car",), 7.0, 4.6) == 7.0  # never before the window
    assert cause_in_horizon_s(samples, ("car",), 0.0, 4.6, horizon_s=2.0) == 8.0  # gap <= 20 m: x >= 75.4 (frame 16)
    # a car ahead going as fast as the ego is never within reach
    moving = [snap(5.0 * k, v_other=10.0) for k in range(20)]
    assert cause_in_horizon_s(moving, ("car",), 0.0, 4.6) == float("inf")
    assert cause_in_horizon_s(samples, ("nobody",), 0.0, 4.6) == float("inf")
