"""Scene filters: YAML read/write, the shipped navsafe filters, NAVSIM's window extraction."""

from pathlib import Path

import pytest

from navsafe.data.loader import SceneLoader
from navsafe.data.logs import write_log
from navsafe.data.scene_filter import (
    SceneFilter,
    SceneFilterError,
    extract_windows,
    read_data_split,
    read_scene_filter,
    write_scene_filter,
)
from tests.conftest import NAVSAFE_SPLIT, straight_log_frames


def test_yaml_round_trip(tmp_path: Path):
    sf = SceneFilter(num_history_frames=3, num_future_frames=5, frame_interval=2, has_route=False,
                     max_scenes=7, log_names=("a", "b"), tokens=("t1",))
    back = read_scene_filter(write_scene_filter(tmp_path / "f.yaml", sf))
    assert back == sf
    text = (tmp_path / "f.yaml").read_text()
    assert "_target_: navsim.common.dataclasses.SceneFilter" in text


needs_split = pytest.mark.skipif(not NAVSAFE_SPLIT.is_dir(), reason=f"{NAVSAFE_SPLIT} not present")


@needs_split
def test_reads_navsim_navsafe_filters():
    sf = read_scene_filter(NAVSAFE_SPLIT / "scene_filter_navsafe_two_stage.yaml")
    assert (sf.num_history_frames, sf.num_future_frames, sf.frame_interval, sf.has_route) == (4, 16, 1, True)
    assert len(sf.log_names) == 36 and len(set(sf.tokens)) == 164
    assert sf.extra["include_synthetic_scenes"] is True
    tokens = (NAVSAFE_SPLIT / "navsafe_first_stage_tokens_derived.txt").read_text().split()
    assert sorted(set(sf.tokens)) == sorted(tokens)
    # the train_test_split YAML resolves its scene_filter default as Hydra would, here by file name
    ext = read_scene_filter(NAVSAFE_SPLIT / "warmup_navsafe_two_stage_extended.yaml")
    assert ext.num_future_frames == 8 and len(set(ext.tokens)) == 277
    assert read_data_split(NAVSAFE_SPLIT / "navsafe_two_stage.yaml") == "test"


@needs_split
def test_builtin_copy_matches_shared():
    from navsafe.splits import builtin_scene_filter, navsafe_first_stage_tokens

    assert builtin_scene_filter("navsafe_two_stage") == read_scene_filter(NAVSAFE_SPLIT / "scene_filter_navsafe_two_stage.yaml")
    assert len(navsafe_first_stage_tokens()) == 164


def test_bad_yaml_names_file_and_key(tmp_path: Path):
    p = tmp_path / "bad.yaml"
    p.write_text("num_history_frames: -2\n")
    with pytest.raises(SceneFilterError, match=r"bad\.yaml.*num_history_frames"):
        read_scene_filter(p)
    p.write_text("tokens: 'abc'\n")
    with pytest.raises(SceneFilterError, match="tokens"):
        read_scene_filter(p)
    p.write_text(": : :\n  - [")
    with pytest.raises(SceneFilterError, match="invalid YAML"):
        read_scene_filter(p)


def test_window_cut_short_windows_and_route():
    frames = straight_log_frames(n=20, empty_route_at=(6,))
    sf = SceneFilter(num_history_frames=4, num_future_frames=10, frame_interval=1)
    windows = list(extract_windows("log-a", frames, sf))
    starts = [w.start for w in windows]
    # windows of 14 frames fit for start 0..6; start 3 has frame h-1 = 6 with an empty route
    assert starts == [0, 1, 2, 4, 5, 6]
    assert all(w.token == frames[w.start + 3]["token"] for w in windows)
    # no route check
    assert len(list(extract_windows("log-a", frames, SceneFilter(frame_interval=1, has_route=False)))) == 7
    # default interval = num_frames: non-overlapping
    assert [w.start for w in extract_windows("log-a", frames, SceneFilter())] == [0]
    # token filter
    keep = (frames[5 + 3]["token"],)
    assert [w.start for w in extract_windows("log-a", frames, SceneFilter(frame_interval=1, tokens=keep))] == [5]


def test_loader_applies_log_names_and_max_scenes(tmp_path: Path):
    for name in ("log-a", "log-b"):
        write_log(tmp_path / "navsim_logs" / "test" / f"{name}.pkl", straight_log_frames(name, n=16))
    all_scenes = SceneLoader(tmp_path, "test", SceneFilter(frame_interval=1))
    assert len(all_scenes) == 6 and {all_scenes.log_of(t) for t in all_scenes.tokens()} == {"log-a", "log-b"}
    only_b = SceneLoader(tmp_path, "test", SceneFilter(frame_interval=1, log_names=("log-b",)))
    assert {only_b.log_of(t) for t in only_b.tokens()} == {"log-b"}
    capped = SceneLoader(tmp_path, "test", SceneFilter(frame_interval=1, max_scenes=4))
    assert len(capped) == 4
