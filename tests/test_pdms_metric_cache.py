"""Metric cache (spec §3): the real-format sample's caches must be what NAVSIM cached, score as NAVSIM
scored, round-trip bit-identically and build resumably."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import shapely

from navsafe.data.loader import SceneLoader
from navsafe.pdms.api import score_trajectories
from navsafe.pdms.metric_cache import (
    FORMAT_VERSION,
    MAGIC,
    MANIFEST,
    MetricCache,
    MetricCacheError,
    MetricCacheStore,
    build_metric_cache,
    read_metadata,
)
from navsafe.pdms.states import RESULT_COLUMNS
from tests.conftest import REALFORMAT_EXPECTED, REALFORMAT_LOCAL_ORIGIN

EXPECTED = REALFORMAT_EXPECTED
LOCAL_ORIGIN = REALFORMAT_LOCAL_ORIGIN
TOKENS = list(EXPECTED.get("metric_cache", {}))
SUBSCORES = RESULT_COLUMNS[:7]  # NAVSIM's PDMResults columns


@pytest.fixture(scope="module")
def loader(realformat_loader):
    return realformat_loader


@pytest.fixture(scope="module")
def caches(loader):
    return {t: build_metric_cache(loader.load(t)) for t in loader.tokens()}


# ------------------------------------------------------------------------------- NAVSIM's values
@pytest.mark.parametrize("token", TOKENS)
def test_cache_matches_navsim(caches, token):
    exp = EXPECTED["metric_cache"][token]
    mc = caches[token]
    assert list(mc.route_lane_ids) == exp["route_lane_ids"]
    length = float(shapely.length(shapely.linestrings(mc.centerline[:, :2])))
    assert abs(length - exp["centerline_length"]) < 1e-3
    assert np.abs(mc.centerline[0, :2] - LOCAL_ORIGIN - exp["centerline_first_xy_local"]).max() < 1e-3
    assert len(mc.trajectory_poses) == exp["pdm_closed_num_states"]
    every_1s = mc.trajectory_poses[::10].copy()
    every_1s[:, :2] -= LOCAL_ORIGIN
    want = np.asarray(exp["pdm_closed_rear_axle_local_every_1s"])
    assert (
        np.abs(every_1s[:, :2] - want[:, :2]).max() < 1e-3
        and np.abs(every_1s[:, 2] - want[:, 2]).max() < 1e-4
    )
    init = mc.initial_state[:3].copy()
    init[:2] -= LOCAL_ORIGIN
    want_init = np.asarray(exp["initial_ego_state_rear_axle_local"])
    assert np.abs(init[:2] - want_init[:2]).max() < 1e-3 and abs(init[2] - want_init[2]) < 1e-4
    assert np.all(mc.initial_state[7:] == 0.0)
    assert list(mc.map_polygon_ids) == exp["drivable_map_tokens"]
    assert list(mc.map_polygon_types) == exp["drivable_map_types"]
    assert mc.num_observation_steps == exp["observation_num_maps"] == 51
    present = [sorted(np.asarray(mc.track_ids)[mc.track_present[s]].tolist()) for s in (0, 50)]
    assert present == [exp["observation_tokens_t0"], exp["observation_tokens_t50"]]


@pytest.mark.parametrize("token", TOKENS)
def test_human_and_constant_velocity_scores_match_navsim(loader, caches, token):
    exp = EXPECTED["metric_cache"][token]
    scene = loader.load(token, with_map=False)
    speed = float(np.hypot(*scene.current_frame.ego_status.ego_velocity_mps))
    cv = np.zeros((8, 3))
    cv[:, 0] = 0.5 * np.arange(1, 9) * speed
    df = score_trajectories(
        np.stack([scene.get_future_trajectory(8).poses, cv]), caches[token].scoring_context()
    )
    for row, name in enumerate(("pdm_score_human", "pdm_score_constant_velocity")):
        for col in SUBSCORES:
            assert abs(df[col][row] - exp[name][col]) < 1e-3, (name, col, df[col][row], exp[name][col])


def test_observation_interpolation_rules(caches):
    mc = caches[TOKENS[-1]]
    # a track whose last sighting is before 5 s is absent at the end (7 of 8 tokens at t = 5.0 s)
    gone = ~mc.track_present[50]
    assert gone.sum() == 1
    j = int(np.flatnonzero(gone)[0])
    last = int(np.flatnonzero(mc.track_present[:, j])[-1])
    assert mc.track_present[: last + 1, j].all() and not mc.track_present[last + 1 :, j].any()
    # static types carry zero velocity; headings are wrapped
    static = np.array([t not in ("vehicle", "pedestrian", "bicycle") for t in mc.track_types])
    assert np.all(mc.track_velocities_mps[:, static] == 0.0)
    assert np.all(np.abs(mc.track_headings_rad[mc.track_present]) <= np.pi)


def test_single_sighting_track_is_in_every_step(loader):
    scene = loader.load(TOKENS[0])
    frames = list(scene.frames)
    h = scene.metadata.num_history_frames
    cur = frames[h + 2]  # a box seen only at t = 1.5 s
    anns = cur.annotations
    extra = dataclasses.replace(
        anns,
        boxes=np.vstack([anns.boxes, [[30.0, 20.0, 0.0, 4.0, 2.0, 1.5, 0.2]]]),
        names=(*anns.names, "vehicle"),
        velocity_3d=np.vstack([anns.velocity_3d, [[3.0, 0.0, 0.0]]]),
        instance_tokens=(*anns.instance_tokens, "i"),
        track_tokens=(*anns.track_tokens, "only_once"),
    )
    frames[h + 2] = dataclasses.replace(cur, annotations=extra)
    mc = build_metric_cache(dataclasses.replace(scene, frames=tuple(frames)))
    j = mc.track_ids.index("only_once")
    assert mc.track_present[:, j].all()
    assert np.all(mc.track_centers_xy[:, j] == mc.track_centers_xy[0, j])  # unchanged, not extrapolated


def test_unbuildable_token_reports_the_reason(loader):
    scene = loader.load(TOKENS[0])
    frames = list(scene.frames)
    h = scene.metadata.num_history_frames
    frames[h - 1] = dataclasses.replace(frames[h - 1], roadblock_ids=("99999",))
    with pytest.raises(MetricCacheError, match="99999"):
        build_metric_cache(dataclasses.replace(scene, frames=tuple(frames)))
    short = dataclasses.replace(scene, frames=scene.frames[: h + 5])
    with pytest.raises(MetricCacheError, match="future frames"):
        build_metric_cache(short)


# ------------------------------------------------------------------------------------- storage
def test_round_trip_is_bit_identical(caches, tmp_path):
    mc = caches[TOKENS[2]]
    path = mc.save(tmp_path / mc.log_name / f"{mc.token}.nsmc")
    header = read_metadata(path)
    assert header["format_version"] == FORMAT_VERSION and path.read_bytes().startswith(MAGIC)
    back = MetricCache.load(path)
    for f in dataclasses.fields(MetricCache):
        a, b = getattr(mc, f.name), getattr(back, f.name)
        if f.name == "map_polygons":
            assert len(a) == len(b)
            for pa, pb in zip(a, b, strict=True):
                ca, cb = shapely.get_coordinates(pa), shapely.get_coordinates(pb)
                assert ca.tobytes() == cb.tobytes() and shapely.equals_exact(pa, pb, tolerance=0.0)
        elif isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), f.name
        elif f.name == "epdms":  # NAVSIM v2's additions: every array bit for bit, ids, polygons exactly
            assert a is not None and b is not None
            for g in dataclasses.fields(a):
                x, y = getattr(a, g.name), getattr(b, g.name)
                if g.name == "red_light_polygons":
                    assert all(shapely.equals_exact(p, q, tolerance=0.0) for p, q in zip(x, y, strict=True))
                elif isinstance(x, np.ndarray):
                    assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), g.name
                else:
                    assert x == y, g.name
        else:
            assert a == b, f.name
    assert read_metadata(path)["token"] == mc.token
    poses = np.zeros((1, 8, 3))
    assert score_trajectories(poses, mc.scoring_context()).equals(
        score_trajectories(poses, back.scoring_context())
    )


@pytest.mark.parametrize("damage", ["truncate", "flip_payload", "other_version", "not_a_cache", "pickle",
                                    "array_outside_payload"])
def test_damaged_cache_files_are_refused_with_the_path(caches, tmp_path, damage):
    import json
    import pickle
    import struct

    mc = caches[TOKENS[2]]
    path = mc.save(tmp_path / f"{mc.token}.nsmc")
    data = path.read_bytes()
    start = len(MAGIC) + 8
    (n,) = struct.unpack_from("<Q", data, len(MAGIC))
    header, payload = json.loads(data[start:start + n]), data[start + n:]

    def rewrite(new_header: dict, new_payload: bytes) -> bytes:
        h = json.dumps(new_header).encode()
        return MAGIC + struct.pack("<Q", len(h)) + h + new_payload

    if damage == "truncate":
        data = data[: len(data) - 100]
    elif damage == "flip_payload":
        raw = bytearray(payload)
        raw[len(raw) // 2] ^= 0xFF
        data = data[: start + n] + bytes(raw)
    elif damage == "other_version":
        data = rewrite({**header, "format_version": 1}, payload)
    elif damage == "not_a_cache":
        data = b"PK\x03\x04 an old npz"
    elif damage == "pickle":
        data = pickle.dumps({"token": mc.token})
    else:
        header["arrays"][0]["offset"] = len(payload)
        data = rewrite(header, payload)
    path.write_bytes(data)
    with pytest.raises(MetricCacheError, match=str(path).replace(".", r"\.")):
        MetricCache.load(path)


def test_a_torn_file_in_a_store_is_removed_and_rebuilt(loader, tmp_path):
    store = MetricCacheStore(tmp_path / "cache")
    store.build(loader, TOKENS[:2], backend="sequential")
    good = store.load(TOKENS[0])
    path = store.path(TOKENS[0])
    path.write_bytes(path.read_bytes()[:-10])  # what a power cut after the rename can leave
    again = MetricCacheStore(tmp_path / "cache")
    assert again.has(TOKENS[0])  # the index cannot tell ...
    with pytest.raises(MetricCacheError, match="removed it, the next run rebuilds it"):
        again.load(TOKENS[0])  # ... reading can
    assert not path.exists() and not MetricCacheStore(tmp_path / "cache").has(TOKENS[0])
    report = MetricCacheStore(tmp_path / "cache").build(loader, TOKENS[:2], backend="sequential")
    assert report.built == [TOKENS[0]] and report.skipped == [TOKENS[1]]
    assert MetricCache.load(path).trajectory_poses.tobytes() == good.trajectory_poses.tobytes()


def test_store_build_is_resumable(loader, tmp_path):
    store = MetricCacheStore(tmp_path / "cache")
    first = store.build(loader, TOKENS[:3], backend="sequential")
    assert first.built == TOKENS[:3] and not first.failed and store.tokens() == sorted(TOKENS[:3])
    log = loader.log_of(TOKENS[3])
    stale = tmp_path / "cache" / log / f".{TOKENS[3]}.nsmc.4242.tmp"
    stale.write_bytes(b"half-written")
    (tmp_path / "cache" / MANIFEST).unlink()  # the manifest is rebuilt from the files on disk
    store = MetricCacheStore(tmp_path / "cache")
    assert store.tokens() == sorted(TOKENS[:3]) and not store.has(TOKENS[3])
    second = store.build(loader, backend="sequential")
    assert sorted(second.skipped) == sorted(TOKENS[:3]) and second.built == TOKENS[3:]
    third = MetricCacheStore(tmp_path / "cache").build(loader, backend="sequential")
    assert third.built == [] and sorted(third.skipped) == sorted(TOKENS)
    manifest = json.loads((tmp_path / "cache" / MANIFEST).read_text())
    assert sorted(manifest["entries"]) == sorted(TOKENS)
    entry = manifest["entries"][TOKENS[0]]
    assert entry["path"] == f"{log}/{TOKENS[0]}.nsmc" and entry["config_hash"] == store.config_hash
    assert store.load(TOKENS[4]).token == TOKENS[4]


class _BrokenRouteLoader:
    """A loader whose second token has a route that is not in the map."""

    def __init__(self, loader: SceneLoader, broken: str) -> None:
        self._loader, self._broken = loader, broken

    def tokens(self):
        return self._loader.tokens()[:2]

    def log_of(self, token):
        return self._loader.log_of(token)

    def input_digest(self, token):
        return self._loader.input_digest(token)

    def __contains__(self, token):
        return token in self._loader

    def load(self, token, **kwargs):
        scene = self._loader.load(token, **kwargs)
        if token != self._broken:
            return scene
        h = scene.metadata.num_history_frames
        frames = list(scene.frames)
        frames[h - 1] = dataclasses.replace(frames[h - 1], roadblock_ids=("424242",))
        return dataclasses.replace(scene, frames=tuple(frames))


def test_failed_token_is_reported_not_raised(loader, tmp_path):
    store = MetricCacheStore(tmp_path / "cache")
    seen = []
    report = store.build(
        _BrokenRouteLoader(loader, TOKENS[1]),
        backend="sequential",
        progress=lambda done, total, token: seen.append((done, total, token)),
    )
    assert report.built == [TOKENS[0]] and list(report.failed) == [TOKENS[1]]
    assert "424242" in report.failed[TOKENS[1]]
    assert seen == [(1, 2, TOKENS[0]), (2, 2, TOKENS[1])]
    assert "424242" in store.failures()[TOKENS[1]]
    with pytest.raises(MetricCacheError, match="last build failed"):
        store.load(TOKENS[1])


def test_store_builds_in_worker_processes(loader, tmp_path):
    store = MetricCacheStore(tmp_path / "cache")
    report = store.build(loader, TOKENS[:2], workers=2, backend="process")
    assert sorted(report.built) == sorted(TOKENS[:2]) and not report.failed
    ref = build_metric_cache(loader.load(TOKENS[0]))
    assert store.load(TOKENS[0]).trajectory_poses.tobytes() == ref.trajectory_poses.tobytes()


def _token_and_poses(cache, loader):
    """A module-level ``after`` for the store's workers: what it sees of the cache just built."""
    return {"token": cache.token, "log_name": loader.log_of(cache.token), "poses": cache.trajectory_poses.tolist()}


@pytest.mark.parametrize("backend", ["sequential", "process"])
def test_after_runs_on_each_built_cache_and_reports_back(loader, tmp_path, backend):
    """``after`` runs in the worker on the cache it has just written (what the world's filter scores),
    ``on_after`` gets its result per built token; failed and skipped tokens get none."""
    store = MetricCacheStore(tmp_path / "cache")
    store.build(loader, TOKENS[:1], backend="sequential")
    got = {}
    report = store.build(loader, TOKENS[:4], workers=2, backend=backend, after=_token_and_poses,
                         on_after=lambda token, result: got.setdefault(token, result))
    assert report.skipped == [TOKENS[0]] and sorted(report.built) == sorted(TOKENS[1:4]) == sorted(got)
    for token, result in got.items():
        assert result["token"] == token and result["log_name"] == loader.log_of(token)
        assert result["poses"] == store.load(token).trajectory_poses.tolist()
    failed = {}
    report = MetricCacheStore(tmp_path / "other").build(_BrokenRouteLoader(loader, TOKENS[1]), backend="sequential",
                                                        after=_token_and_poses, on_after=failed.setdefault)
    assert list(report.failed) == [TOKENS[1]] and list(failed) == [TOKENS[0]]
