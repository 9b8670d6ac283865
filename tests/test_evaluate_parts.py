"""Pieces of evaluation runs: output validation, the journal, per-category tables, backends."""

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from navsafe.data.scene import Trajectory, TrajectorySampling
from navsafe.evaluate.categories import OVERALL, category_table, read_category_map, to_markdown
from navsafe.evaluate.results import Journal, RunFolderError, invalid_row, rows_to_table
from navsafe.evaluate.stats import MACRO, MICRO
from navsafe.evaluate.validate import InvalidAgentOutput, trajectory_poses
from navsafe.parallel import map_tokens


@pytest.mark.parametrize(
    ("output", "reason"),
    [
        (None, "None"),
        (np.full((8, 3), np.nan), "NaN or inf"),
        (np.array([[np.inf, 0, 0]] * 8), "NaN or inf"),
        (np.zeros((7, 3)), "shape"),
        (np.zeros((8, 2)), "shape"),
        (np.array([["a", "b", "c"]] * 8), "dtype"),
        (Trajectory(np.zeros((4, 3)), TrajectorySampling(num_poses=4, interval_s=0.5)), "sampling"),
    ],
)
def test_bad_agent_outputs(output, reason):
    with pytest.raises(InvalidAgentOutput, match=reason):
        trajectory_poses(output)


def test_good_agent_outputs():
    assert trajectory_poses(np.ones((8, 3), dtype=np.float32)).dtype == np.float64
    assert trajectory_poses(Trajectory(np.ones((8, 3)))).shape == (8, 3)


def _row(token, pdms, valid=True):
    row = invalid_row(token, "log", "boom") if not valid else {
        "token": token, "log_name": "log", "no_at_fault_collisions": 1.0, "drivable_area_compliance": 1.0,
        "ego_progress": pdms, "time_to_collision_within_bound": 1.0, "comfort": 1.0,
        "driving_direction_compliance": 1.0, "pdms": pdms, "progress_raw_m": 10.0, "valid": True, "error": None}
    return row


def test_journal_resume_and_truncated_line(tmp_path: Path):
    j = Journal(tmp_path / "journal.jsonl", "abc")
    j.append(_row("t1", 0.5))
    j.append(_row("t2", 0.0, valid=False))
    with (tmp_path / "journal.jsonl").open("a") as fh:
        fh.write('{"config_hash": "abc", "row": {"tok')  # killed mid-write
    rows = j.load()
    assert set(rows) == {"t1", "t2"} and rows["t2"]["valid"] is False
    table = rows_to_table(rows.values())
    assert table.num_rows == 2 and math.isnan(table.column("pdms")[1].as_py())
    with pytest.raises(RunFolderError, match="another configuration"):
        Journal(tmp_path / "journal.jsonl", "other").load()


def test_category_table_counts_invalid_as_zero():
    df = pd.DataFrame([_row("a", 1.0), _row("b", 0.5), _row("c", 0.0, valid=False), _row("d", 0.8)])
    cats = {"a": "Roundabout", "b": "Roundabout", "c": "Yielding"}
    t = category_table(df, cats)
    assert t.loc["Roundabout", "pdms"] == pytest.approx(0.75)
    assert t.loc["Yielding", "pdms"] == 0.0 and t.loc["Yielding", "n_invalid"] == 1
    assert t.loc[OVERALL, "pdms"] == pytest.approx((1.0 + 0.5 + 0.0 + 0.8) / 4)
    assert t.loc["ordinary", "n_tokens"] == 1 and "(uncategorised)" not in t.index
    # tokens the map calls ordinary (or an older spelling of it) share the one ordinary row
    merged = category_table(df, {**cats, "d": "(uncategorised)", "b": "ordinary"})
    assert merged.loc["ordinary", "n_tokens"] == 2
    # rows: the categories in the paper's order (Roundabout first, Yielding last), ordinary, the overall rows
    assert list(merged.index) == ["Roundabout", "Yielding", "ordinary", MICRO, MACRO, OVERALL]
    # navsafe micro: the category tokens a, b, c; macro: the mean of Roundabout's 0.75 and Yielding's 0
    assert t.loc[MICRO, "pdms"] == pytest.approx(1.5 / 3) and t.loc[MICRO, "n_tokens"] == 3
    assert t.loc[MACRO, "pdms"] == pytest.approx(0.375) and t.loc[MACRO, "n_invalid"] == 1
    dropped = category_table(df, cats, invalid_as_zero=False)
    assert dropped.loc[OVERALL, "pdms"] == pytest.approx((1.0 + 0.5 + 0.8) / 3)
    # NAVSIM's way: Yielding's one token is invalid, so it has no mean, and macro is Roundabout's
    assert math.isnan(dropped.loc["Yielding", "pdms"]) and dropped.loc[MACRO, "pdms"] == pytest.approx(0.75)
    assert dropped.loc[MICRO, "pdms"] == pytest.approx(0.75) and dropped.loc[MICRO, "n_invalid"] == 1
    # no category at all: no navsafe rows
    assert list(category_table(df, {}).index) == ["ordinary", OVERALL]
    md = to_markdown(t, title="x")
    assert "| Roundabout | 100.0 | 100.0 | 100.0 | 75.0 | 100.0 | 100.0 | 75.0 | 2 | 0 |" in md  # NC DAC DDC EP TTC C PDMS


def test_read_category_map_formats(tmp_path: Path):
    (tmp_path / "c.csv").write_text("token,category\nabc,Roundabout\n")
    assert read_category_map(tmp_path / "c.csv") == {"abc": "Roundabout"}
    (tmp_path / "old.csv").write_text("token,category\nabc,Roundabout\ndef,(uncategorised)\nghi,none\njkl,\n")
    assert read_category_map(tmp_path / "old.csv") == {"abc": "Roundabout", "def": "ordinary", "ghi": "ordinary",
                                                       "jkl": "ordinary"}  # runs written before navsafe.categories
    (tmp_path / "old.json").write_text('{"abc": "Yielding", "def": "(uncategorised)"}')
    assert read_category_map(tmp_path / "old.json") == {"abc": "Yielding", "def": "ordinary"}
    (tmp_path / "bad.csv").write_text("tok,cat\nabc,Roundabout\n")
    with pytest.raises(ValueError, match="bad.csv.*token, category"):
        read_category_map(tmp_path / "bad.csv")


def _square(x):
    return x * x


@pytest.mark.parametrize("backend", ["sequential", "process"])
def test_backends_give_all_results(backend):
    assert sorted(map_tokens(_square, list(range(7)), backend=backend, workers=2)) == [i * i for i in range(7)]


def _must_not_run():
    raise AssertionError("the initializer ran for no items")


@pytest.mark.parametrize("backend", ["sequential", "process"])
def test_no_items_start_no_initializer(backend):
    assert list(map_tokens(_square, [], backend=backend, workers=2, initializer=_must_not_run)) == []


def _env_and_pid(name):
    import os

    return os.environ.get(name), os.getpid()


def test_pool_workers_see_the_parents_environment_of_now(monkeypatch):
    """Workers fork from a fork server started by the first pool; they still see the parent's
    environment as it is when their pool starts, as spawned workers would."""
    list(map_tokens(_square, [1, 2], workers=2))  # the fork server is running from here on
    monkeypatch.setenv("NAVSAFE_TEST_ENV", "set-after-the-first-pool")
    import os

    out = list(map_tokens(_env_and_pid, ["NAVSAFE_TEST_ENV"] * 4, workers=2))
    assert all(env == "set-after-the-first-pool" for env, _ in out)
    assert all(pid != os.getpid() for _, pid in out)  # they ran in workers
    monkeypatch.delenv("NAVSAFE_TEST_ENV")
    assert all(env is None for env, _ in map_tokens(_env_and_pid, ["NAVSAFE_TEST_ENV"] * 2, workers=2))


def test_ray_backend_local_mode():
    pytest.importorskip("ray")
    assert sorted(map_tokens(_square, list(range(5)), backend="ray", workers=1)) == [i * i for i in range(5)]
