"""The nuPlan map layer: reader against the realformat sample, builder round trip, schema, errors."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pyogrio
import pyogrio.raw
import pytest
import shapely
from shapely.geometry import box

from navsafe.data import map_gpkg as gp
from navsafe.data.map_api import (
    MapLayer,
    NuPlanMap,
    StopLineType,
    discrete_path,
    load_map,
    path_length_m,
)
from navsafe.data.map_builder import MapBuilder, offset_polyline, write_maps
from navsafe.data.map_gpkg import MapFormatError

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
SAMPLE = SHARED / "realformat-sample"
SAMPLE_LOCATION = "us-pa-pittsburgh-hazelwood"
SAMPLE_GPKG = SAMPLE / "maps" / SAMPLE_LOCATION / "9.17.1937" / "map.gpkg"
ORIGIN = np.array([589700.0, 4473400.0])  # local origin of the sample (README "The scene")

needs_sample = pytest.mark.skipif(not SAMPLE.is_dir(), reason=f"realformat sample not found at {SAMPLE}")


def _angle_close(a: float, b: float, tol: float = 1e-5) -> bool:
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi) < tol


def _snapshot(root: Path) -> dict[str, tuple[int, int]]:
    return {
        str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(root.rglob("*"))
    }


# --- (1) the realformat sample, read with our reader ----------------------------------------------


@pytest.fixture(scope="module")
def expected() -> dict:
    return json.loads((SAMPLE / "expected" / "real_reader_outputs.json").read_text())


@pytest.fixture(scope="module")
def sample_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if not SAMPLE.is_dir():
        pytest.skip(f"realformat sample not found at {SAMPLE}")
    root = tmp_path_factory.mktemp("realformat") / "maps"
    shutil.copytree(SAMPLE / "maps", root)
    return root


@pytest.fixture(scope="module")
def sample_map(sample_root: Path) -> NuPlanMap:
    return load_map(sample_root, SAMPLE_LOCATION)


@needs_sample
def test_sample_map_metadata(sample_map: NuPlanMap, expected: dict) -> None:
    assert sample_map.location == expected["map"]["map_name"]
    assert sample_map.location_version == expected["map"]["version"]
    assert sample_map.projected_crs == "epsg:32617"
    assert sorted(gp.list_layers(sample_map.gpkg_path)) == sorted(expected["map"]["vector_layers_in_gpkg"])
    assert load_map(sample_map.gpkg_path.parents[2], SAMPLE_LOCATION) is sample_map  # cached per root


@needs_sample
def test_sample_proximal_ids(sample_map: NuPlanMap, expected: dict) -> None:
    for name, case in expected["proximal"].items():
        layers = [MapLayer[k] for k in case["ids"]]
        got = sample_map.proximal_ids(case["point_utm"], case["radius_m"], layers)
        assert {layer.name: ids for layer, ids in got.items()} == case["ids"], name


@needs_sample
def test_sample_point_queries(sample_map: NuPlanMap, expected: dict) -> None:
    for name, case in expected["points"].items():
        point = case["point_utm"]
        for key, value in case.items():
            if key.startswith("all_"):
                assert sample_map.ids_at(point, MapLayer[key[4:]]) == value, (name, key)
            elif key.startswith("nearest_"):
                object_id, distance_m = sample_map.nearest(point, MapLayer[key[8:]])
                assert object_id == value[0], (name, key)
                assert distance_m == pytest.approx(value[1], abs=1e-5), (name, key)
        assert sample_map.is_in_layer(point, MapLayer.DRIVABLE_AREA) == case["is_in_DRIVABLE_AREA"], name


@needs_sample
def test_sample_drivable_area_layer(sample_map: NuPlanMap, expected: dict) -> None:
    layer = expected["drivable_area_layer"]
    assert sample_map.layer_ids(MapLayer.DRIVABLE_AREA) == layer["fids"]
    polygons = sample_map.polygons(MapLayer.DRIVABLE_AREA, layer["fids"])
    assert shapely.union_all(polygons).area == pytest.approx(layer["union_area_m2"], abs=1e-3)


def _check_path(summary: dict, path_id: str | None, path: np.ndarray | None) -> None:
    assert path_id == summary["id"]
    assert path is not None
    assert path.shape == (summary["num_points"], 3)
    assert path_length_m(path) == pytest.approx(summary["length"], abs=1e-5)
    for got, want in ((path[0], summary["first"]), (path[-1], summary["last"])):
        np.testing.assert_allclose(got[:2] - ORIGIN, want[:2], atol=1e-5)
        assert _angle_close(float(got[2]), want[2]), (got, want)


@needs_sample
def test_sample_lanes(sample_map: NuPlanMap, expected: dict) -> None:
    assert sample_map.layer_ids(MapLayer.LANE) == list(expected["lanes"])
    for lane_id, want in expected["lanes"].items():
        lane = sample_map.lane(lane_id)
        assert lane.layer == MapLayer.LANE
        assert lane.roadblock_id == want["roadblock"] == want["parent"]
        assert lane.index == want["index"]
        assert lane.speed_limit_mps == pytest.approx(want["speed_limit_mps"])
        _check_path(want["baseline"], lane.baseline_path_id, lane.baseline_path)
        _check_path(want["left_boundary"], lane.left_boundary_id, lane.left_boundary)
        _check_path(want["right_boundary"], lane.right_boundary_id, lane.right_boundary)
        assert list(lane.incoming_ids) == want["incoming"]
        assert list(lane.outgoing_ids) == want["outgoing"]
        assert lane.adjacent_left_id == want["adjacent_left"]
        assert lane.adjacent_right_id == want["adjacent_right"]
        assert lane.polygon.area == pytest.approx(want["polygon_area"], abs=1e-3)
        assert sample_map.lane_edge(lane_id) is lane


@needs_sample
def test_sample_lane_connectors(sample_map: NuPlanMap, expected: dict) -> None:
    assert sample_map.layer_ids(MapLayer.LANE_CONNECTOR) == list(expected["lane_connectors"])
    for connector_id, want in expected["lane_connectors"].items():
        connector = sample_map.lane_connector(connector_id)
        assert connector.layer == MapLayer.LANE_CONNECTOR
        assert connector.roadblock_id == want["roadblock_connector"] == want["parent"]
        assert connector.speed_limit_mps == pytest.approx(want["speed_limit_mps"])
        _check_path(want["baseline"], connector.baseline_path_id, connector.baseline_path)
        _check_path(want["left_boundary"], connector.left_boundary_id, connector.left_boundary)
        _check_path(want["right_boundary"], connector.right_boundary_id, connector.right_boundary)
        assert list(connector.incoming_ids) == want["incoming"]
        assert list(connector.outgoing_ids) == want["outgoing"]
        assert connector.has_traffic_lights == want["has_traffic_lights"]
        assert list(connector.stop_line_ids) == want["stop_lines"]
        assert connector.polygon.area == pytest.approx(want["polygon_area"], abs=1e-3)
    assert sample_map.lane_connector("64104").stop_line_ids == ("66101",)  # README: 64104 stop_lines


@needs_sample
def test_sample_roadblocks(sample_map: NuPlanMap, expected: dict) -> None:
    assert sample_map.layer_ids(MapLayer.ROADBLOCK) == list(expected["roadblocks"])
    for roadblock_id, want in expected["roadblocks"].items():
        roadblock = sample_map.roadblock(roadblock_id)
        assert list(roadblock.interior_ids) == want["interior"]
        assert list(roadblock.incoming_ids) == want["incoming"]
        assert list(roadblock.outgoing_ids) == want["outgoing"]
        assert roadblock.intersection_id is None
        assert roadblock.polygon.area == pytest.approx(want["area"], abs=1e-3)
    assert sample_map.layer_ids(MapLayer.ROADBLOCK_CONNECTOR) == list(expected["roadblock_connectors"])
    for connector_id, want in expected["roadblock_connectors"].items():
        connector = sample_map.roadblock_connector(connector_id)
        assert list(connector.interior_ids) == want["interior"]
        assert list(connector.incoming_ids) == want["incoming"]
        assert list(connector.outgoing_ids) == want["outgoing"]
        assert connector.intersection_id == want["intersection"]
        assert connector.polygon.area == pytest.approx(want["area"], abs=1e-3)


@needs_sample
def test_sample_polygon_layers_and_stop_lines(sample_map: NuPlanMap, expected: dict) -> None:
    for name in ("INTERSECTION", "CARPARK_AREA", "CROSSWALK", "WALKWAYS", "STOP_LINE"):
        layer = MapLayer[name]
        assert sample_map.layer_ids(layer) == list(expected[name]), name
        for object_id, area in expected[name].items():
            assert sample_map.map_object(layer, object_id).polygon.area == pytest.approx(area, abs=1e-3)
    for stop_id, stop_type in expected["STOP_LINE_types"].items():
        stop = sample_map.stop_line(stop_id)
        assert stop.stop_type == stop_type == StopLineType.TRAFFIC_LIGHT


@needs_sample
def test_sample_route_and_centerline(sample_map: NuPlanMap, expected: dict) -> None:
    cache = expected["metric_cache"]["151f80e488140255"]
    # README "Scene": route roadblock_ids = ['62101', '65102', '62105'] (repeats are dropped).
    assert sample_map.route_lane_ids(["62101", "65102", "62105", "62105"]) == cache["route_lane_ids"]
    centerline = sample_map.centerline(["63103", "64104", "63109"])  # the lane path PDM follows
    assert centerline.shape[1] == 3
    assert path_length_m(centerline) == pytest.approx(cache["centerline_length"], abs=1e-4)
    np.testing.assert_allclose(centerline[0, :2] - ORIGIN, cache["centerline_first_xy_local"], atol=1e-6)
    with pytest.raises(KeyError, match="neither a ROADBLOCK nor a ROADBLOCK_CONNECTOR"):
        sample_map.route_lane_ids(["99999"])


@needs_sample
def test_sample_empty_locations_and_no_writes(sample_root: Path, sample_map: NuPlanMap) -> None:
    before = _snapshot(sample_root)
    sample_map.validate()
    for location in gp.NUPLAN_LOCATIONS:
        other = load_map(sample_root, location)
        if location != SAMPLE_LOCATION:
            assert other.layer_ids(MapLayer.LANE_CONNECTOR) == []
            assert other.proximal_ids((0.0, 0.0), 10.0, [MapLayer.LANE_CONNECTOR]) == {
                MapLayer.LANE_CONNECTOR: []
            }
            with pytest.raises(MapFormatError, match="layer 'lanes_polygons' is missing"):
                other.layer_ids(MapLayer.LANE)
    assert _snapshot(sample_root) == before  # the reader writes nothing (no .maplocks)


# --- (2) builder round trip ------------------------------------------------------------------------


def _small_map() -> tuple[MapBuilder, dict[str, str]]:
    """A 3-arm junction: W (2 lanes) -> E (2 lanes) straight, W lane 1 -> S right turn."""
    b = MapBuilder(SAMPLE_LOCATION, origin_xy_m=(589700.0, 4473400.0))
    ids: dict[str, str] = {}
    ids["inter"] = b.add_intersection(box(-8, -10, 8, 3.5), is_traffic_light=True)
    ids["w"] = b.add_roadblock(id=100)
    ids["w0"] = b.add_lane(ids["w"], [(-50, 1.75), (-8, 1.75)], width_m=3.5, speed_limit_mps=10.0, id="200")
    ids["w1"] = b.add_lane(
        ids["w"], np.column_stack([np.linspace(-50, -8, 43), np.full(43, -1.75)]), width_m=3.5
    )
    ids["e"] = b.add_roadblock()
    ids["e0"] = b.add_lane(ids["e"], [(8, 1.75), (50, 1.75)], width_m=3.5, speed_limit_mps=10.0)
    ids["e1"] = b.add_lane(ids["e"], [(8, -1.75), (50, -1.75)], width_m=3.5, speed_limit_mps=10.0)
    ids["s"] = b.add_roadblock()
    s_lane = box(-3.5, -50, 0, -10)
    ids["s0"] = b.add_lane(ids["s"], [(-1.75, -10), (-1.75, -50)], polygon=s_lane, speed_limit_mps=8.0)
    ids["stop"] = b.add_stop_line(box(-9, -3.5, -8, 3.5))
    ids["c0"] = b.add_lane_connector(
        ids["w0"], ids["e0"], intersection_id=ids["inter"], traffic_light_stop_line_ids=[ids["stop"]]
    )
    ids["c1"] = b.add_lane_connector(ids["w1"], ids["e1"], intersection_id=ids["inter"])
    ids["c2"] = b.add_lane_connector(
        ids["w1"], ids["s0"], intersection_id=ids["inter"], traffic_light_stop_line_ids=[ids["stop"]]
    )
    ids["crosswalk"] = b.add_crosswalk(box(-3.5, -14, 0, -12))
    ids["walkway"] = b.add_walkway(box(-50, 3.5, -8, 6))
    ids["carpark"] = b.add_carpark_area(box(-40, -30, -20, -15), heading=90.0)
    ids["driveway"] = b.add_generic_drivable_area(box(-32, -15, -28, -3.5))
    return b, ids


@pytest.fixture(scope="module")
def built_root(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, MapBuilder, dict[str, str]]:
    builder, ids = _small_map()
    root = tmp_path_factory.mktemp("built") / "maps"
    builder.write(root)
    return root, builder, ids


def _column_values(values: np.ndarray) -> list[object]:
    """Comparable python values: NULL / NaN / masked -> None, numbers as float, text as str."""
    if isinstance(values, np.ma.MaskedArray):
        return [None if m else float(v) for v, m in zip(values.data, np.ma.getmaskarray(values), strict=True)]
    out: list[object] = []
    for v in np.asarray(values, dtype=object).tolist():
        if v is None or (isinstance(v, float) and math.isnan(v)):
            out.append(None)
        elif isinstance(v, (int, float, np.integer, np.floating)):
            out.append(float(v))
        else:
            out.append(str(v))
    return out


def test_builder_round_trip_layers(built_root: tuple[Path, MapBuilder, dict[str, str]]) -> None:
    root, builder, _ = built_root
    built = builder.build()
    m = load_map(root, SAMPLE_LOCATION)
    assert m.projected_crs == builder.crs == "epsg:32617"
    for name, layer in built.items():
        raw = m.raw_layer(name)
        assert raw.fids.tolist() == [str(f) for f in layer.fids], name
        assert raw.crs == builder.crs
        assert shapely.equals_exact(raw.geometry, layer.geometry, tolerance=1e-6).all(), name
        assert list(raw.columns.columns) == list(layer.columns), name
        for column, values in layer.columns.items():
            stored = raw.columns[column].to_numpy(dtype=object)
            assert _column_values(stored) == _column_values(values), (name, column)


def test_builder_round_trip_semantics(built_root: tuple[Path, MapBuilder, dict[str, str]]) -> None:
    root, _, ids = built_root
    m = load_map(root, SAMPLE_LOCATION)
    assert ids["w"] == "100" and ids["w0"] == "200"
    w0, w1, e0, e1, s0 = (m.lane(ids[k]) for k in ("w0", "w1", "e0", "e1", "s0"))
    assert (w0.index, w1.index, w0.roadblock_id) == (0, 1, ids["w"])
    assert (w0.adjacent_left_id, w0.adjacent_right_id, w1.adjacent_left_id) == (None, ids["w1"], ids["w0"])
    assert w0.speed_limit_mps == 10.0 and w1.speed_limit_mps is None  # NULL speed limit
    np.testing.assert_allclose(
        w1.baseline_path[:, :2] - ORIGIN,
        np.column_stack([np.linspace(-50, -8, 43), np.full(43, -1.75)]),
        atol=1e-6,
    )
    np.testing.assert_allclose(w0.left_boundary[[0, -1], :2] - ORIGIN, [[-50, 3.5], [-8, 3.5]], atol=1e-6)
    assert e0.right_boundary_id == e1.left_boundary_id  # coincident boundaries are shared
    assert w0.right_boundary_id != w1.left_boundary_id  # different vertex counts: not shared
    assert w0.polygon.area == pytest.approx(42 * 3.5, abs=1e-4)
    assert s0.polygon.area == pytest.approx(40 * 3.5, abs=1e-4)
    assert (w1.outgoing_ids, e1.incoming_ids, s0.incoming_ids) == (
        (ids["c1"], ids["c2"]),
        (ids["c1"],),
        (ids["c2"],),
    )

    c0, c1, c2 = (m.lane_connector(ids[k]) for k in ("c0", "c1", "c2"))
    assert (c0.incoming_ids, c0.outgoing_ids) == ((ids["w0"],), (ids["e0"],))
    assert c0.roadblock_id == c1.roadblock_id != c2.roadblock_id
    assert (c0.has_traffic_lights, c1.has_traffic_lights, c2.has_traffic_lights) == (True, False, True)
    assert (c0.stop_line_ids, c1.stop_line_ids, c2.stop_line_ids) == ((ids["stop"],), (), (ids["stop"],))
    assert c0.speed_limit_mps == 10.0 and c1.speed_limit_mps is None
    np.testing.assert_allclose(c2.baseline_path[0, :2], w1.baseline_path[-1, :2], atol=1e-6)
    np.testing.assert_allclose(c2.baseline_path[-1, :2], s0.baseline_path[0, :2], atol=1e-6)
    assert _angle_close(float(c2.baseline_path[-1, 2]), -math.pi / 2, tol=0.1)  # last chord
    assert c0.baseline_length_m == pytest.approx(16.0, abs=1e-6)
    assert c2.polygon.area == pytest.approx(3.5 * c2.baseline_length_m, rel=1e-3)
    assert int(m.raw_layer(gp.LAYER_LANE_CONNECTORS).columns.loc[ids["c2"], "turn_type_fid"]) == 2  # RIGHT

    rbc = m.roadblock_connector(c0.roadblock_id)
    assert (rbc.interior_ids, rbc.incoming_ids, rbc.outgoing_ids) == (
        (ids["c0"], ids["c1"]),
        (ids["w"],),
        (ids["e"],),
    )
    assert rbc.intersection_id == ids["inter"]
    west = m.roadblock(ids["w"])
    assert west.interior_ids == (ids["w1"], ids["w0"]) and west.incoming_ids == ()  # fid order: 2 < 200
    assert set(west.outgoing_ids) == {c0.roadblock_id, c2.roadblock_id}
    assert west.polygon.area == pytest.approx(2 * 42 * 3.5, abs=1e-3)

    assert m.route_lane_ids([ids["w"], c2.roadblock_id, ids["s"]]) == [
        ids["w1"],
        ids["w0"],
        ids["c2"],
        ids["s0"],
    ]
    centerline = m.centerline([ids["w1"], ids["c2"], ids["s0"]])
    assert path_length_m(centerline) == pytest.approx(42 + c2.baseline_length_m + 40, abs=1e-6)

    crosswalk = m.raw_layer(gp.LAYER_CROSSWALKS).columns.loc[ids["crosswalk"]]
    assert crosswalk["lane_fids"] == ids["s0"]
    assert m.layer_ids(MapLayer.DRIVABLE_AREA)[-2:] == [ids["driveway"], ids["carpark"]]
    local = np.array([[-30, 0], [0, 0], [-30, -10], [-30, -20], [-60, 0], [-20, 5]]) + ORIGIN
    np.testing.assert_array_equal(
        m.is_in_layer_xy(local, MapLayer.DRIVABLE_AREA), [True, True, True, True, False, False]
    )
    assert m.ids_at(ORIGIN + np.array([-30, 1]), MapLayer.LANE) == [ids["w0"]]
    assert m.ids_at(ORIGIN + np.array([0, 1.75]), MapLayer.LANE_CONNECTOR) == [ids["c0"]]
    near = m.proximal_ids(ORIGIN, 5.0, [MapLayer.LANE, MapLayer.LANE_CONNECTOR, MapLayer.INTERSECTION])
    assert near == {
        MapLayer.LANE: [],
        MapLayer.LANE_CONNECTOR: [ids["c0"], ids["c1"], ids["c2"]],
        MapLayer.INTERSECTION: [ids["inter"]],
    }
    assert m.nearest(ORIGIN + np.array([-60, 1.75]), MapLayer.LANE) == (ids["w0"], pytest.approx(10.0))
    per_layer = m.nearest_per_layer(ORIGIN + np.array([-30, 1]), [MapLayer.LANE, MapLayer.WALKWAYS])
    assert per_layer[MapLayer.LANE] == (ids["w0"], 0.0)
    assert per_layer[MapLayer.WALKWAYS][0] == ids["walkway"]
    assert per_layer[MapLayer.WALKWAYS][1] == pytest.approx(2.5)


def test_builder_writes_every_location(built_root: tuple[Path, MapBuilder, dict[str, str]]) -> None:
    root, _, _ = built_root
    index = json.loads((root / "nuplan-maps-v1.0.json").read_text())
    assert sorted(index) == sorted(gp.NUPLAN_LOCATIONS)
    for location in gp.NUPLAN_LOCATIONS:
        entry = index[location]
        assert entry == {"version": gp.NUPLAN_LOCATION_VERSIONS[location], "layers": {}}
        path = root / location / entry["version"] / "map.gpkg"
        layers = {str(name): kind for name, kind in pyogrio.list_layers(path)}
        assert {"meta", "lane_connectors"} <= set(layers)
        if location != SAMPLE_LOCATION:
            assert set(layers) == {"meta", "lane_connectors"}
            assert pyogrio.read_info(path, layer="lane_connectors")["features"] == 0
            assert pyogrio.read_info(path, layer="lane_connectors")["crs"] == "EPSG:4326"
        assert load_map(root, location).projected_crs == gp.NUPLAN_LOCATION_CRS[location]


def test_map_pickles_as_its_arguments(built_root: tuple[Path, MapBuilder, dict[str, str]]) -> None:
    """For process pools: a pickled map carries only its path and names and reloads lazily."""
    import pickle

    root, _, ids = built_root
    m = load_map(root, SAMPLE_LOCATION)
    m.lane(ids["w0"])
    clone = pickle.loads(pickle.dumps(m))
    assert len(pickle.dumps(m)) < 1000
    assert clone.lane(ids["w0"]).outgoing_ids == m.lane(ids["w0"]).outgoing_ids


def test_write_maps_keeps_other_locations(tmp_path: Path) -> None:
    first, _ = _small_map()
    write_maps(tmp_path, [first])
    other = MapBuilder("sg-one-north")
    rb = other.add_roadblock()
    lane = other.add_lane(rb, [(0, 0), (10, 0)], width_m=3.0)
    write_maps(tmp_path, [other])
    assert load_map(tmp_path, "sg-one-north").layer_ids(MapLayer.LANE) == [lane]
    assert len(load_map(tmp_path, SAMPLE_LOCATION).layer_ids(MapLayer.LANE)) == 5  # not replaced


# --- (3) written layer and column names are what nuplan-devkit reads ------------------------------

# Layers and columns nuplan-devkit v1.2 reads, taken from its source:
#   nuplan/common/maps/nuplan_map/nuplan_map.py: _vector_layer_mapping, _LANE_CONNECTOR_POLYGON_LAYER,
#       _initialize_drivable_area (road_segments, intersections, generic_drivable_areas, carpark_areas),
#       _get_lane (lane_fid), _get_all_lane_connectors (lane_connector_fid)
#   nuplan/common/maps/nuplan_map/lane.py: lane_group_fid, lane_index, left/right_boundary_fid,
#       speed_limit_mps; lane_connectors entry_lane_fid / exit_lane_fid; baseline_paths lane_fid
#   nuplan/common/maps/nuplan_map/lane_connector.py: exit_lane_fid, entry_lane_fid, speed_limit_mps,
#       lane_group_connector_fid, traffic_light_stop_line_fids; baseline_paths lane_connector_fid;
#       gen_lane_connectors_scaled_width_polygons lane_connector_fid, left/right_boundary_fid
#   nuplan/common/maps/nuplan_map/roadblock.py, roadblock_connector.py: from_lane_group_fid,
#       to_lane_group_fid, intersection_fid
#   nuplan/common/maps/nuplan_map/stop_line.py: stop_polygon_type_fid
#   nuplan/database/maps_db/gpkg_mapsdb.py: meta (key, value; key projectedCoordSystem), lane_connectors
NUPLAN_DEVKIT_LAYERS: dict[str, set[str]] = {
    "meta": {"key", "value"},
    "lanes_polygons": {
        "lane_fid",
        "lane_group_fid",
        "lane_index",
        "left_boundary_fid",
        "right_boundary_fid",
        "speed_limit_mps",
    },
    "lane_groups_polygons": set(),
    "lane_connectors": {
        "exit_lane_fid",
        "entry_lane_fid",
        "lane_group_connector_fid",
        "speed_limit_mps",
        "traffic_light_stop_line_fids",
    },
    "gen_lane_connectors_scaled_width_polygons": {
        "lane_connector_fid",
        "left_boundary_fid",
        "right_boundary_fid",
    },
    "lane_group_connectors": {"from_lane_group_fid", "to_lane_group_fid", "intersection_fid"},
    "baseline_paths": {"lane_fid", "lane_connector_fid"},
    "boundaries": set(),
    "intersections": set(),
    "stop_polygons": {"stop_polygon_type_fid"},
    "crosswalks": set(),
    "walkways": set(),
    "carpark_areas": set(),
    "road_segments": set(),
    "generic_drivable_areas": set(),
}


def test_written_gpkg_has_nuplan_devkit_layers_and_columns(
    built_root: tuple[Path, MapBuilder, dict[str, str]],
) -> None:
    root, builder, _ = built_root
    path = builder.gpkg_path(root)
    layers = {str(name): kind for name, kind in pyogrio.list_layers(path)}
    assert set(NUPLAN_DEVKIT_LAYERS) <= set(layers)
    for name, columns in NUPLAN_DEVKIT_LAYERS.items():
        info = pyogrio.read_info(path, layer=name)
        assert columns <= set(info["fields"].tolist()), name
        assert info["fid_column"] == "fid"
        if name == "meta":
            assert info["geometry_type"] is None and info["crs"] is None
        else:
            assert info["crs"] == "EPSG:4326", name  # stored like the real maps, reprojected on read
            assert info["geometry_type"] == (
                "LineString" if name in gp.LAYER_GEOMETRY_TYPES else "Polygon"
            ), name
    _, _, _, (keys, values) = pyogrio.raw.read(path, layer="meta")
    assert dict(zip(keys.tolist(), values.tolist(), strict=True)) == {
        "projectedCoordSystem": "epsg:32617",
        "geographicCoordSystem": "epsg:4326",
        "version": "9.17.1937",
    }
    stop_text = pyogrio.raw.read(path, layer="lane_connectors", columns=["traffic_light_stop_line_fids"])[3][
        0
    ]
    assert all(isinstance(v, str) for v in stop_text)  # never NULL: nuplan calls .replace on it


@needs_sample
def test_written_gpkg_schema_equals_realformat_sample(
    built_root: tuple[Path, MapBuilder, dict[str, str]],
) -> None:
    """Same layers, columns, types, CRS, fid and geometry column as the sample the real readers accept."""

    def schema(path: Path) -> dict[str, tuple]:
        out = {}
        for name, kind in pyogrio.list_layers(path):
            info = pyogrio.read_info(path, layer=name)
            fields = tuple(zip(info["fields"].tolist(), info["dtypes"].tolist(), strict=True))
            out[str(name)] = (kind, info["crs"], fields, info["fid_column"], info["geometry_name"])
        return out

    root, builder, _ = built_root
    assert schema(builder.gpkg_path(root)) == schema(SAMPLE_GPKG)
    empty = SAMPLE / "maps" / "sg-one-north" / "9.17.1964" / "map.gpkg"
    assert schema(root / "sg-one-north" / "9.17.1964" / "map.gpkg") == schema(empty)


# --- (4) clear one-line errors ---------------------------------------------------------------------


def _write_variant(
    path: Path, builder: MapBuilder, *, skip_layer: str = "", drop: tuple[str, str] = ("", ""), edit=None
) -> Path:
    """Write ``builder``'s map by hand, leaving out a layer / a column, or editing columns."""
    gp.write_meta(path, builder.crs, builder.location_version)
    for name, layer in builder.build().items():
        if name == skip_layer:
            continue
        columns = {c: v for c, v in layer.columns.items() if (name, c) != drop}
        if edit is not None:
            columns = edit(name, columns)
        gp.write_layer(path, name, layer.geometry, columns, fids=layer.fids, source_crs=builder.crs)
    return path


def _variant_root(tmp_path: Path, builder: MapBuilder, **kwargs) -> Path:
    write_maps(tmp_path, [builder])
    gpkg = builder.gpkg_path(tmp_path)
    gpkg.unlink()
    _write_variant(gpkg, builder, **kwargs)
    return gpkg


def _one_line(error: pytest.ExceptionInfo[BaseException]) -> str:
    message = str(error.value)
    assert "\n" not in message
    return message


def test_error_missing_layer(tmp_path: Path) -> None:
    builder, ids = _small_map()
    gpkg = _variant_root(tmp_path, builder, skip_layer="baseline_paths")
    m = load_map(tmp_path, SAMPLE_LOCATION)
    assert m.layer_ids(MapLayer.LANE)  # other layers still load
    with pytest.raises(MapFormatError) as error:
        m.lane(ids["w0"])
    message = _one_line(error)
    assert str(gpkg) in message and "'baseline_paths'" in message and "missing" in message
    with pytest.raises(MapFormatError, match="baseline_paths"):
        m.validate()


def test_error_missing_column(tmp_path: Path) -> None:
    builder, ids = _small_map()
    gpkg = _variant_root(tmp_path, builder, drop=("lanes_polygons", "speed_limit_mps"))
    with pytest.raises(MapFormatError) as error:
        load_map(tmp_path, SAMPLE_LOCATION).lane(ids["w0"])
    message = _one_line(error)
    assert str(gpkg) in message and "'lanes_polygons'" in message and "'speed_limit_mps'" in message


def test_error_missing_connector_column(tmp_path: Path) -> None:
    builder, _ = _small_map()
    _variant_root(tmp_path, builder, drop=("lane_connectors", "traffic_light_stop_line_fids"))
    with pytest.raises(
        MapFormatError, match="layer 'lane_connectors' has no column 'traffic_light_stop_line_fids'"
    ):
        load_map(tmp_path, SAMPLE_LOCATION).validate()


def test_error_missing_meta_crs(tmp_path: Path) -> None:
    path = tmp_path / "map.gpkg"
    gp.write_layer(
        path,
        "meta",
        None,
        {"key": np.array(["version"], dtype=object), "value": np.array(["1"], dtype=object)},
    )
    with pytest.raises(MapFormatError) as error:
        NuPlanMap(path, "x")
    message = _one_line(error)
    assert str(path) in message and "'meta'" in message and "projectedCoordSystem" in message


def test_error_json_and_location(tmp_path: Path) -> None:
    with pytest.raises(MapFormatError, match=r"nuplan-maps-v1\.0\.json: map version file not found"):
        load_map(tmp_path, SAMPLE_LOCATION)
    gp.write_map_versions(tmp_path)
    with pytest.raises(MapFormatError, match="did you mean 'us-ma-boston'"):
        load_map(tmp_path, "us-ma-bostn")
    (tmp_path / "nuplan-maps-v1.0.json").write_text('{"sg-one-north": {"layers": {}}}')
    with pytest.raises(MapFormatError, match="location 'sg-one-north' has no 'version'"):
        load_map(tmp_path / ".", "sg-one-north")


def test_builder_input_errors() -> None:
    b = MapBuilder(SAMPLE_LOCATION)
    rb = b.add_roadblock(id=5)
    with pytest.raises(ValueError, match="id 5 is already used"):
        b.add_walkway(box(0, 0, 1, 1), id=5)
    with pytest.raises(ValueError, match="positive integer"):
        b.add_walkway(box(0, 0, 1, 1), id="lane-a")
    with pytest.raises(ValueError, match="unknown roadblock id '6'"):
        b.add_lane(6, [(0, 0), (1, 0)], width_m=3.0)
    with pytest.raises(ValueError, match="needs polygon or width_m"):
        b.add_lane(rb, [(0, 0), (1, 0)])
    with pytest.raises(ValueError, match="not a nuPlan location"):
        MapBuilder("mars-base")


# --- real-world variants the reader must accept -----------------------------------------------------


def test_reader_tolerates_text_ids_extra_columns_and_nulls(tmp_path: Path) -> None:
    builder, ids = _small_map()

    def edit(name: str, columns: dict) -> dict:
        columns = dict(columns)
        if name == "lanes_polygons":  # ids as text, lane_fid absent, an unknown extra column
            columns["lane_group_fid"] = np.array(
                [str(int(v)) for v in columns["lane_group_fid"]], dtype=object
            )
            del columns["lane_fid"]
            columns["surface"] = np.array(["asphalt"] * len(columns["lane_index"]), dtype=object)
        if name == "lane_connectors":  # float ids, spaces in the stop line list
            columns["exit_lane_fid"] = np.asarray(columns["exit_lane_fid"], dtype=np.float64)
            columns["traffic_light_stop_line_fids"] = np.array(
                [f" {v}" if v else v for v in columns["traffic_light_stop_line_fids"]], dtype=object
            )
        if name == "lane_group_connectors":  # NULL intersection
            columns["intersection_fid"] = np.ma.MaskedArray(
                np.zeros(len(columns["intersection_fid"]), np.int64), mask=True
            )
        return columns

    _variant_root(tmp_path, builder, edit=edit)
    m = load_map(tmp_path, SAMPLE_LOCATION)
    lane = m.lane(ids["w1"])
    assert lane.roadblock_id == ids["w"] and lane.outgoing_ids == (ids["c1"], ids["c2"])
    assert m.roadblock(ids["w"]).interior_ids == (ids["w1"], ids["w0"])
    connector = m.lane_connector(ids["c2"])
    assert connector.incoming_ids == (ids["w1"],) and connector.stop_line_ids == (ids["stop"],)
    assert m.roadblock_connector(connector.roadblock_id).intersection_id is None
    assert "surface" in m.raw_layer("lanes_polygons").columns


# --- small pieces ---------------------------------------------------------------------------------


def test_discrete_path_matches_nuplan_headings() -> None:
    path = discrete_path(shapely.LineString([(0, 0), (1, 0), (1, 1), (0, 1)]))
    np.testing.assert_allclose(path[:, 2], [0.0, math.pi / 2, math.pi, math.pi])  # last repeats
    with pytest.raises(ValueError, match="at least 2 vertices"):
        discrete_path(np.zeros((1, 2)))


def test_offset_polyline_keeps_vertices_and_width() -> None:
    theta = np.linspace(0, math.pi / 2, 20)
    arc = np.column_stack([10 * np.cos(theta), 10 * np.sin(theta)])  # counter-clockwise, left = inward
    left = offset_polyline(arc, 1.5)
    assert left.shape == arc.shape
    np.testing.assert_allclose(np.linalg.norm(left, axis=1), 8.5, atol=0.02)


def test_vectorised_queries_match_loop(built_root: tuple[Path, MapBuilder, dict[str, str]]) -> None:
    root, _, _ = built_root
    m = load_map(root, SAMPLE_LOCATION)
    rng = np.random.default_rng(7)
    points = ORIGIN + rng.uniform(-60, 60, size=(200, 2))
    for layer in (MapLayer.DRIVABLE_AREA, MapLayer.LANE, MapLayer.LANE_CONNECTOR, MapLayer.WALKWAYS):
        inside = m.is_in_layer_xy(points, layer)
        polygons = m.polygons(
            layer,
            m.layer_ids(layer)
            if layer != MapLayer.LANE_CONNECTOR
            else m.raw_layer(gp.LAYER_LANE_CONNECTOR_POLYGONS).ids("lane_connector_fid"),
        )
        loop = [any(p.contains(shapely.Point(xy)) for p in polygons) for xy in points]
        np.testing.assert_array_equal(inside, loop)
        ids, distances = m.nearest_xy(points, layer)
        geoms = [m.geometry(layer, i) for i in m.layer_ids(layer)]
        for xy, got_id, got_d in zip(points, ids, distances, strict=True):
            d = np.array([g.distance(shapely.Point(xy)) for g in geoms])
            assert got_d == pytest.approx(d.min())
            assert got_id == m.layer_ids(layer)[int(np.argmin(d))]


@needs_sample
def test_map_gpkg_file_is_the_loaded_maps_file_without_reading_it(sample_root: Path, sample_map: NuPlanMap,
                                                                  tmp_path: Path) -> None:
    from navsafe.data.map_api import map_gpkg_file

    assert map_gpkg_file(sample_root, SAMPLE_LOCATION) == sample_map.gpkg_path
    assert map_gpkg_file(sample_root, SAMPLE_LOCATION + ".gpkg") == sample_map.gpkg_path
    with pytest.raises(MapFormatError, match="no location 'nowhere'"):
        map_gpkg_file(sample_root, "nowhere")
    # a map file that is not a GeoPackage: its path is found (nothing read), the load fails
    root = tmp_path / "broken"
    shutil.copytree(sample_root, root)
    path = map_gpkg_file(root, SAMPLE_LOCATION)
    path.write_bytes(b"not a geopackage")
    with pytest.raises(MapFormatError):
        load_map(root, SAMPLE_LOCATION)


def test_a_layer_stored_multipolygon_serves_one_part_polygons_as_polygons(tmp_path: Path) -> None:
    """One lane drawn in two parts makes the writer store the whole lanes layer MULTIPOLYGON (as
    any GeoPackage writer does); every other lane reads back as the Polygon it was, and the
    scorer's map context names the one it cannot use."""
    from shapely.geometry import MultiPolygon

    from navsafe.errors import NavsafeError
    from navsafe.pdms.map_context import MapContext

    builder, ids = _small_map()
    split = MultiPolygon([box(-3.5, -50, 0, -31), box(-3.5, -29, 0, -10)])
    s = builder.add_roadblock()
    two = builder.add_lane(s, [(-1.75, -10), (-1.75, -50)], polygon=split, speed_limit_mps=8.0)
    root = tmp_path / "maps"
    builder.write(root)
    import sqlite3

    with sqlite3.connect(builder.gpkg_path(root)) as con:
        stored = dict(con.execute("select table_name, geometry_type_name from gpkg_geometry_columns"))
    assert stored[gp.LAYER_LANES] == "MULTIPOLYGON"
    m = load_map(root, SAMPLE_LOCATION)
    built = builder.build()[gp.LAYER_LANES]
    fids = [str(f) for f in built.fids]
    for key in ("w0", "w1", "e0", "e1", "s0"):
        polygon = m.lane(ids[key]).polygon
        assert polygon.geom_type == "Polygon", key
        assert polygon.equals_exact(built.geometry[fids.index(ids[key])], 1e-6), key
    assert m.lane(two).polygon.geom_type == "MultiPolygon"
    lane_polygons = [m.lane(ids["w0"]).polygon, m.lane(two).polygon]
    with pytest.raises(NavsafeError, match=f"lane {two} is a MultiPolygon of 2 parts"):
        MapContext((ids["w0"], two), (MapLayer.LANE, MapLayer.LANE), lane_polygons, frozenset(),
                   np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    assert len(MapContext((ids["w0"],), (MapLayer.LANE,), lane_polygons[:1], frozenset(),
                          np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])).polygons) == 1
