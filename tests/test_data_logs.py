"""Log pickles: round trips, numpy-1 compatible writing, and the restricted unpickler."""

import os
import pickle
import pickletools
from pathlib import Path

import numpy as np
import pytest

from navsafe.data.logs import LogFormatError, read_log, write_log
from tests.conftest import REALFORMAT, straight_log_frames


def test_round_trip(tmp_path: Path):
    frames = straight_log_frames(n=6)
    path = write_log(tmp_path / "navsim_logs" / "test" / "log-a.pkl", frames)
    back = read_log(path)
    assert len(back) == 6
    for a, b in zip(frames, back):
        assert a.keys() == b.keys()
        assert a["token"] == b["token"]
        assert np.array_equal(a["anns"]["gt_boxes"], b["anns"]["gt_boxes"])
        assert a["traffic_lights"] == b["traffic_lights"]
        assert a["cams"].keys() == b["cams"].keys()
    assert not list(path.parent.glob("*.tmp"))


def test_written_pickle_uses_numpy1_names(tmp_path: Path):
    path = write_log(tmp_path / "l.pkl", straight_log_frames(n=2))
    names = {arg for op, arg, _ in pickletools.genops(path.read_bytes())
             if op.name in ("SHORT_BINUNICODE", "BINUNICODE", "UNICODE") and "numpy" in str(arg)}
    assert "numpy.core.multiarray" in names
    assert not any(n.startswith("numpy._core") for n in names)


def test_fast_numpy1_pickle_is_byte_identical_to_the_pure_python_one_and_leaves_numpy_as_it_was():
    import io

    from numpy._core import multiarray

    from navsafe.data.logs import _dumps_numpy1, _Numpy1CompatPickler

    frames = straight_log_frames(n=4)
    frames[0]["extra"] = [np.float32(1.5), np.int64(3), np.zeros((2, 3), dtype=np.float16)]
    buffer = io.BytesIO()
    _Numpy1CompatPickler(buffer, protocol=4).dump(frames)
    assert _dumps_numpy1(frames) == buffer.getvalue()
    assert multiarray._reconstruct.__module__ == multiarray.scalar.__module__ == "numpy._core.multiarray"
    assert b"numpy._core" in pickle.dumps(np.zeros(2), protocol=4)  # other pickles untouched


def test_reads_the_real_format_sample():
    if not REALFORMAT.exists():
        pytest.skip("shared realformat-sample missing")
    frames = read_log(next((REALFORMAT / "navsim_logs" / "test").glob("*.pkl")))
    assert len(frames) == 28
    assert frames[4]["token"] == "151f80e488140255"


def test_truncated_pickle_gives_one_line_error(tmp_path: Path):
    good = write_log(tmp_path / "good.pkl", straight_log_frames(n=3))
    bad = tmp_path / "bad.pkl"
    bad.write_bytes(good.read_bytes()[:-40])
    with pytest.raises(LogFormatError) as info:
        read_log(bad)
    msg = str(info.value)
    assert str(bad) in msg and "\n" not in msg


def test_garbage_file(tmp_path: Path):
    bad = tmp_path / "garbage.pkl"
    bad.write_bytes(b"this is not a pickle at all")
    with pytest.raises(LogFormatError, match="garbage.pkl"):
        read_log(bad)


class _Exploit:
    def __reduce__(self):
        return (os.system, ("touch PWNED_BY_PICKLE",))


def test_pickle_that_runs_code_is_refused_and_runs_nothing(tmp_path: Path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    evil = tmp_path / "evil.pkl"
    evil.write_bytes(pickle.dumps([{"token": "x"}, _Exploit()]))
    with pytest.raises(LogFormatError) as info:
        read_log(evil)
    assert "evil.pkl" in str(info.value) and "refusing" in str(info.value)
    assert "\n" not in str(info.value)
    assert not (tmp_path / "PWNED_BY_PICKLE").exists()


def test_missing_key_names_file_frame_and_key(tmp_path: Path):
    frames = straight_log_frames(n=3)
    del frames[1]["ego2global_rotation"]
    path = tmp_path / "k.pkl"
    path.write_bytes(pickle.dumps(frames))
    with pytest.raises(LogFormatError) as info:
        read_log(path)
    msg = str(info.value)
    assert "k.pkl" in msg and "frame 1" in msg and "ego2global_rotation" in msg and frames[1]["token"] in msg
