"""navsafe.data.root: a data root's layout, synthetic marker, token categories and scene filters."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from navsafe.data.root import SPLIT_LOGS, SPLIT_NAMES, DataRoot, DataRootError, read_marker, synthetic_label


def _root(tmp_path: Path) -> DataRoot:
    root = DataRoot(tmp_path / "world")
    for d in (root.logs_dir("test"), root.logs_dir("trainval"), root.scene_filters_dir, root.world_dir):
        d.mkdir(parents=True)
    for name in ("navtest", "navtest_all", "navtrain", "navtrain_all"):
        root.filter_path(name).write_text("frame_interval: 1\n")
    return root


def test_layout(tmp_path: Path):
    root = DataRoot(str(tmp_path))  # a str is fine; it is kept as a Path
    assert root.path == tmp_path and dataclasses.is_dataclass(root)
    with pytest.raises(dataclasses.FrozenInstanceError):
        root.path = tmp_path / "x"  # type: ignore[misc]
    assert root.logs_dir("test") == tmp_path / "navsim_logs" / "test"
    assert root.sensor_blobs_dir("trainval") == tmp_path / "sensor_blobs" / "trainval"
    assert root.maps_dir == tmp_path / "maps"
    assert root.filter_path("navtest") == tmp_path / "scene_filters" / "navtest.yaml"
    assert root.all_filter_path("navtrain") == tmp_path / "scene_filters" / "navtrain_all.yaml"
    assert root.metric_cache_dir == tmp_path / "metric_cache" and not root.has_metric_cache()
    assert root.feature_cache_dir == tmp_path / "feature_cache"
    assert root.token_categories_path == tmp_path / "navsafe_world" / "token_categories.csv"
    assert root.scenarios_path == tmp_path / "navsafe_world" / "scenarios.json"
    assert root.marker_path == tmp_path / "SYNTHETIC.json"
    assert Path(root) == tmp_path and str(root) == str(tmp_path)


def test_split_names_resolve(tmp_path: Path):
    root = _root(tmp_path)
    assert SPLIT_NAMES == ("navtest", "navtrain", "navsafe", "navval")
    assert root.scene_filter("navtest") == root.filter_path("navtest")
    assert root.scene_filter("navtrain_all") == root.all_filter_path("navtrain")
    assert root.log_split("navtest") == "test" and root.log_split("navtrain_all") == "trainval"
    assert SPLIT_LOGS["navsafe"] == "test"
    own = tmp_path / "elsewhere.yaml"
    own.write_text("frame_interval: 1\n")
    assert root.scene_filter(own) == own and root.scene_filter(str(own)) == own  # a path is a path
    root.filter_path("navsafe").write_text("frame_interval: 1\n")
    assert root.scene_filter("navsafe") == root.filter_path("navsafe")
    assert root.available_filters() == ["navsafe", "navtest", "navtest_all", "navtrain", "navtrain_all"]
    assert root.available_splits() == ["test", "trainval"]


def test_unknown_name_says_the_root_and_the_names(tmp_path: Path):
    root = _root(tmp_path)
    with pytest.raises(DataRootError) as err:
        root.scene_filter("navval")  # a split name this root has no filter for
    msg = str(err.value)
    assert "navval" in msg and str(root.path) in msg and "navtest, navtest_all, navtrain, navtrain_all" in msg
    assert "navsafe, navval" in msg and "\n" not in msg
    with pytest.raises(DataRootError, match=r"scene filter 'navtset'.*navtest"):
        root.scene_filter("navtset")
    with pytest.raises(DataRootError, match="no scene filters here"):
        DataRoot(tmp_path / "empty").scene_filter("navtest")
    with pytest.raises(DataRootError, match="unknown NAVSIM split 'navhard'"):
        root.log_split("navhard")
    with pytest.raises(ValueError):  # DataRootError is a ValueError: the CLI prints it as one line
        root.scene_filter("missing/file.yaml")


def test_marker_and_label(tmp_path: Path):
    root = _root(tmp_path)
    assert not root.is_synthetic and root.marker() is None and root.synthetic_label() is None
    root.write_marker({"generator": "navsafe-world/test", "seed": 3})
    assert root.is_synthetic and json.loads(root.marker_path.read_text())["synthetic"] is True
    assert root.marker() == read_marker(root.path) == {"synthetic": True, "generator": "navsafe-world/test", "seed": 3}
    label = root.synthetic_label()
    assert label == synthetic_label(root.path) == "SYNTHETIC DATA (navsafe embedded world, generator navsafe-world/test, seed 3)"
    from navsafe.world import labels  # the old import still works, and is the same function

    assert labels.synthetic_label is synthetic_label and labels.MARKER_FILE == "SYNTHETIC.json"


def test_token_categories(tmp_path: Path):
    root = _root(tmp_path)
    assert root.token_categories() is None  # real data: no world sidecar
    root.token_categories_path.write_text(
        "token,split,log_name,category,log_category,in_event_window\n"
        "a,test,log1,Roundabout,Roundabout,True\nb,test,log1,ordinary,Roundabout,False\n"
        "c,test,log2,(uncategorised),ordinary,False\nd,test,log2,none,ordinary,False\n")
    assert root.token_categories() == {"a": "Roundabout", "b": "ordinary", "c": "ordinary", "d": "ordinary"}
    root.token_categories_path.write_text("tok,cat\na,Roundabout\n")
    with pytest.raises(DataRootError, match="token_categories.csv: missing column"):
        root.token_categories()
    with pytest.raises(FileNotFoundError, match="scenarios.json: not a world"):
        root.scenarios()


def test_resolve(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.delenv("OPENSCENE_DATA_ROOT", raising=False)
    with pytest.raises(DataRootError, match="pass --data-root or set OPENSCENE_DATA_ROOT"):
        DataRoot.resolve(None)
    monkeypatch.setenv("OPENSCENE_DATA_ROOT", str(tmp_path))
    assert DataRoot.resolve(None) == DataRoot(tmp_path)
    assert DataRoot.resolve(tmp_path / "x").path == tmp_path / "x"
    root = DataRoot(tmp_path)
    assert DataRoot.resolve(root) is root


def test_evaluate_reads_paths_through_the_root(tmp_path: Path):
    from navsafe.evaluate.run import default_cache_dir, world_categories

    root = _root(tmp_path)
    assert default_cache_dir(root.path, tmp_path / "runs" / "a") == tmp_path / "runs" / "metric_cache"
    root.metric_cache_dir.mkdir()
    (root.metric_cache_dir / "manifest.json").write_text("{}")
    assert default_cache_dir(root.path, tmp_path / "runs" / "a") == root.metric_cache_dir
    assert world_categories(root.path) is None
    root.token_categories_path.write_text("token,category\na,Yielding\n")
    assert world_categories(root.path) == {"a": "Yielding"}
