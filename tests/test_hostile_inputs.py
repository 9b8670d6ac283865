"""Inputs from a hostile submitter or a careless curator: bounded files, a busy or read-only label
queue, names that are not markup in a terminal, a demo whose steps die with it, and messages that
name the file, token or field (docs/security.md)."""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from curation.queue import LabelQueue
from leaderboard import submission as sub
from leaderboard.safe_pickle import UnsafePickleError, safe_loads
from navsafe import limits
from navsafe.cli import build_app
from navsafe.errors import LimitError, NavsafeError

runner = CliRunner()
POSES = np.cumsum(np.tile([[1.0, 0.0, 0.0]], (8, 1)), axis=0)


def _pickle_file(tmp_path: Path, doc: object, name: str = "submission.pkl") -> Path:
    path = tmp_path / name
    path.write_bytes(pickle.dumps(doc, protocol=4))
    return path


# ------------------------------------------------------------------------------ limits (item 7)
def test_a_small_parquet_of_many_repeated_rows_is_refused_from_its_footer(tmp_path, monkeypatch):
    """A few KB of dictionary-encoded repeated rows used to expand to GB while validated: the row
    count is read from the footer and refused before a row is decoded."""
    monkeypatch.setenv("NAVSAFE_LIMIT_ROWS", "1000")
    n = 5000
    table = pa.table({"token": pa.array(["t"] * n).dictionary_encode(),
                      "poses": pa.array([POSES.tolist()] * n, pa.list_(pa.list_(pa.float64(), 3)))})
    path = tmp_path / "bomb.parquet"
    pq.write_table(table, path, use_dictionary=True, compression="zstd")
    # small beside what it decodes to (5,000 x 24 float64, 960 kB): 1.1 kB with pyarrow 26, 31 kB with 27
    assert path.stat().st_size < n * POSES.size * 8 / 20
    with pytest.raises(LimitError, match=r"bomb\.parquet: 5,000 rows, over the limit of 1,000 \(raise it with "
                                         r"\$NAVSAFE_LIMIT_ROWS\)"):
        sub.read_submission(path)


def test_the_findings_2m_row_parquet_is_refused_at_the_default_limit(tmp_path):
    """The finding's file: 2 M rows in a few KB (the poses all null here, so that writing it is
    cheap); refused from the footer at the default bound, before a row is decoded."""
    n = 2_000_000
    table = pa.table({"token": pa.DictionaryArray.from_arrays(pa.array(np.zeros(n, dtype=np.int32)), pa.array(["t"])),
                      "poses": pa.nulls(n, pa.list_(pa.list_(pa.float64(), 3)))})
    path = tmp_path / "bomb2m.parquet"
    pq.write_table(table, path, compression="zstd")
    assert path.stat().st_size < 100_000
    with pytest.raises(LimitError, match=r"bomb2m\.parquet: 2,000,000 rows, over the limit of 200,000"):
        sub.read_submission(path)


def test_a_42_byte_pickle_cannot_build_500_mb(tmp_path):
    class Bomb:
        def __reduce__(self):
            return (bytes, (500_000_000,))

    class ArrayBomb:
        def __reduce__(self):
            return (np.ndarray, ((10**10,),))

    data = pickle.dumps(Bomb(), protocol=4)
    assert len(data) <= 42
    with pytest.raises(UnsafePickleError, match=r"bytes\(500000000\)"):
        safe_loads(data)
    with pytest.raises(LimitError, match="an array in the pickle"):
        safe_loads(pickle.dumps(ArrayBomb(), protocol=4))
    path = _pickle_file(tmp_path, {"team_name": "x", "predictions": [{"t": POSES}], "blob": Bomb()})
    with pytest.raises(sub.SubmissionError, match=r"submission\.pkl: refuses bytes\(500000000\)"):
        sub.read_submission(path)
    # arrays as NAVSIM's pickles hold them still load, in every protocol
    for protocol in (2, 3, 4, 5):
        doc = safe_loads(pickle.dumps({"a": POSES, "b": b"raw"}, protocol=protocol))
        assert np.array_equal(doc["a"], POSES) and doc["b"] == b"raw"


def test_thousands_of_seeds_in_a_small_pickle_are_refused(tmp_path):
    seed = {"t": POSES}
    path = _pickle_file(tmp_path, {"team_name": "x", "predictions": [seed] * 5000})
    assert path.stat().st_size < 20_000  # one dict, 5000 references
    with pytest.raises(LimitError, match=r"'predictions': 5,000 seeds, over the limit of 16"):
        sub.read_submission(path)


def test_deeply_nested_or_circular_metadata_is_one_line_not_a_recursion_error(tmp_path):
    deep_json = tmp_path / "deep.json"
    nested = "[" * 100_000 + "]" * 100_000
    deep_json.write_text(f'{{"navsafe_submission_version": 1, "trajectories": {{}}, "notes": {nested}}}')
    with pytest.raises(LimitError, match=r"deep\.json: JSON nested deeper than Python reads: [\d,]+ levels"):
        sub.read_submission(deep_json)

    value: list = []
    for _ in range(200):  # deeper than the limit (16), shallow enough for pickle itself
        value = [value]
    path = _pickle_file(tmp_path, {"team_name": "x", "predictions": [{"t": POSES}], "notes": value}, "deep.pkl")
    with pytest.raises(LimitError, match=r"deep\.pkl: metadata: 17 levels of nesting, over the limit of 16"):
        sub.read_submission(path)

    loop: list = []
    loop.append(loop)
    path = _pickle_file(tmp_path, {"team_name": "x", "predictions": [{"t": POSES}], "notes": loop}, "loop.pkl")
    with pytest.raises(LimitError, match=r"loop\.pkl: metadata: holds itself"):
        sub.read_submission(path)


def test_file_size_string_length_and_the_limits_own_settings(tmp_path, monkeypatch):
    path = tmp_path / "sub.json"
    sub.write_trajectories_json(path, {"t": POSES}, {"team_name": "x", "notes": "n" * 20_000})
    with pytest.raises(LimitError, match=r"metadata: a string: 20,000 characters, over the limit of 10,000"):
        sub.read_submission(path)
    monkeypatch.setenv("NAVSAFE_LIMIT_STRING_CHARS", "30000")
    assert sub.read_submission(path)[0].metadata["notes"] == "n" * 20_000
    monkeypatch.setenv("NAVSAFE_LIMIT_FILE_BYTES", "100")
    with pytest.raises(LimitError, match=r"sub\.json: submission: [\d,]+ bytes, over the limit of 100 "):
        sub.read_submission(path)
    monkeypatch.setenv("NAVSAFE_LIMIT_FILE_BYTES", "lots")
    with pytest.raises(NavsafeError, match=r"\$NAVSAFE_LIMIT_FILE_BYTES='lots': expected a whole number"):
        limits.limits()


def test_an_integer_of_5000_digits_names_the_file(tmp_path):
    path = tmp_path / "digits.json"
    path.write_text('{"navsafe_submission_version": 1, "trajectories": {"t": [[' + "9" * 5000 + ', 0, 0]]}}')
    with pytest.raises(sub.SubmissionError, match=r"digits\.json: not readable JSON \(Exceeds the limit"):
        sub.read_submission(path)


# ------------------------------------------------------------------------- the queue (11, 12)
def _queue(path: Path) -> Path:
    q = LabelQueue.create(path, split="test", data_label="SYNTHETIC DATA (test)")
    q.enqueue([{"token": f"tok{i}", "log_name": "log-0", "rank": i, "pdms": 0.1, "clip_pdms": 0.5,
                "ego_progress": 0.3} for i in range(3)], split="test")
    q.close()
    return path


def _invoke(args: list[str], **env: str):
    return runner.invoke(build_app(), args, env={"COLUMNS": "200", **env})


def test_a_busy_queue_waits_a_bounded_time_and_says_who_holds_it(tmp_path):
    db = _queue(tmp_path / "q.db")
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sqlite3, sys, time
        c = sqlite3.connect({str(db)!r}, isolation_level=None)
        c.execute("BEGIN IMMEDIATE")
        print("holding", flush=True)
        time.sleep(60)
    """)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "holding"
        t0 = time.monotonic()
        res = _invoke(["curate", "claim", "--db", str(db), "--curator", "ana"], NAVSAFE_QUEUE_WAIT_S="0.5")
        assert time.monotonic() - t0 < 20
        assert res.exit_code == 1, res.output
        assert "busy: another command is writing the queue" in res.output
        assert f"pid {holder.pid}" in res.output and "Traceback" not in res.output
        # readers are not blocked by a writer (WAL): status still answers
        res = _invoke(["curate", "status", "--db", str(db)], NAVSAFE_QUEUE_WAIT_S="0.5")
        assert res.exit_code == 0, res.output
    finally:
        holder.kill()
        holder.wait()


def test_a_read_only_queue_is_read_and_never_called_corrupt(tmp_path, monkeypatch):
    """Root ignores file permissions, so the read-only file system is stood in for by the one
    function that detects it."""
    import curation.queue as queue_mod

    db = _queue(tmp_path / "q.db")
    before = hashlib.sha256(db.read_bytes()).hexdigest()
    monkeypatch.setattr(queue_mod, "read_only_reason", lambda path: "a read-only file system")
    res = _invoke(["curate", "status", "--db", str(db), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output)["items"] == 3
    res = _invoke(["curate", "claim", "--db", str(db), "--curator", "ana"])
    assert res.exit_code == 1
    assert "read-only (a read-only file system); this command changes the queue" in res.output
    assert "corrupt" not in res.output
    assert hashlib.sha256(db.read_bytes()).hexdigest() == before
    # asked for read-only, a writable queue is read-only too
    with LabelQueue.open(db, read_only=True) as q:
        assert q.read_only and q.status()["items"] == 3
        with pytest.raises(NavsafeError, match="read-only"):
            q.claim("ana")


def test_names_with_terminal_escapes_are_refused_and_old_ones_shown_escaped(tmp_path):
    db = _queue(tmp_path / "q.db")
    res = _invoke(["curate", "claim", "--db", str(db), "--curator", "\x1b[2Jmallory"])
    assert res.exit_code == 1 and "control character" in res.output and "\x1b" not in res.output
    res = _invoke(["curate", "category", "add", "--db", str(db), "--code", "EVIL", "--name", "\x1b]0;pwned\x07",
                   "--definition", "x"])
    assert res.exit_code == 1 and "control character" in res.output
    # a queue written before names were checked
    with sqlite3.connect(db) as c:
        c.execute("UPDATE items SET labeller = ?, label = 'RB', state = 'labelled' WHERE token = 'tok0'",
                  ("\x1b[2Jmallory",))
        c.execute("INSERT INTO categories VALUES ('ZZ', ?, 'd', '[]', 'user', NULL, NULL, 99)", ("\x1b[31mred",))
    for args in (["curate", "status", "--db", str(db)], ["curate", "category", "list", "--db", str(db)]):
        res = _invoke(args)
        assert res.exit_code == 0, res.output
        assert "\x1b" not in res.output and "\\x1b" in res.output


# ----------------------------------------------------------------------------------- demo (13)
@pytest.mark.parametrize("how", ["subprocess", "fork"])
def test_a_demo_step_dies_with_the_demo_even_after_kill_9(tmp_path, how: str):
    """The parent runs a step that starts a worker of its own; after kill -9 of the parent the
    kernel ends the step, and the next run ends the worker before writing anything. The step is
    a new program (``subprocess``) or, as the demo runs ``navsafe`` commands, a fork of the
    parent (``fork``, :func:`navsafe.process_group.forked_group`)."""
    from navsafe.process_group import group_members, stop_leftover

    out = tmp_path / "demo"
    (out / "logs").mkdir(parents=True)
    beat = tmp_path / "beat"
    step = tmp_path / "step.py"
    body = textwrap.dedent(f"""
        import subprocess, sys, time
        worker = subprocess.Popen([sys.executable, "-c",
            "import time\\nwhile True:\\n    open({str(beat)!r}, 'a').write('w')\\n    time.sleep(0.05)"])
        print("started", flush=True)
        time.sleep(120)
    """)
    step.write_text(body)
    if how == "subprocess":
        script = textwrap.dedent(f"""
            import sys
            from pathlib import Path
            from navsafe.demo import _run_command
            _run_command([], Path({str(out / 'logs' / '01_step.log')!r}), print, program=[sys.executable, {str(step)!r}])
        """)
    else:
        script = textwrap.dedent(f"""
            import runpy
            from pathlib import Path
            from navsafe.process_group import can_fork, forked_group
            assert can_fork()
            with forked_group(lambda: runpy.run_path({str(step)!r}), Path({str(out / '.running.json')!r}), "step") as c:
                for line in c.stdout:
                    print(line, end="", flush=True)
        """)
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    try:
        assert "started" in parent.stdout.readline()
        record = out / ".running.json"
        info = json.loads(record.read_text())
        assert info["pgid"] != os.getpgid(0)  # its own group
        deadline = time.monotonic() + 10
        while not beat.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
        deadline = time.monotonic() + 10
        while info["pid"] in group_members(info["pgid"]) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert info["pid"] not in group_members(info["pgid"])  # the step: ended by the kernel
        left = group_members(info["pgid"])
        assert left, "the step's worker should outlive it (only the step gets the kernel's signal)"
        stopped = stop_leftover(record)  # what the resumed demo does first
        assert stopped is not None and f"process group {info['pgid']}" in stopped
        assert group_members(info["pgid"]) == [] and not record.exists()
        size = beat.stat().st_size
        time.sleep(0.3)
        assert beat.stat().st_size == size  # nothing writes any more
    finally:
        if parent.poll() is None:
            parent.kill()
        subprocess.run(["pkill", "-f", str(beat)], check=False)


# ---------------------------------------------------------------------------- messages (14)
def test_a_checkpoint_config_with_strings_for_numbers_names_the_file_and_field(tmp_path):
    from centaur.hydra import HydraConfig
    from navsafe.agents import load_agent

    with pytest.raises(NavsafeError, match=r"ck/config.json: model_config: field d_model: '64' is str, expected an "
                                           "integer"):
        HydraConfig.from_json({"d_model": "64"}, "ck/config.json: model_config")
    folder = tmp_path / "mlp"
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps({"model": "ego_status_mlp", "model_config": {"hidden": "512"}}))
    (folder / "model.pt").write_bytes(b"")
    agent = load_agent("ego_status_mlp", checkpoint=str(folder))
    with pytest.raises(NavsafeError, match=r"mlp/config.json: model_config .*expected \{\"hidden\": an integer\}"):
        agent.initialize()
    (folder / "config.json").write_text("[1, 2]")
    with pytest.raises(NavsafeError, match=r"mlp/config.json: the JSON is a list, expected an object"):
        load_agent("ego_status_mlp", checkpoint=str(folder)).initialize()


def test_a_run_manifest_that_is_a_list_names_the_file(tmp_path):
    from curation.rank import read_run

    (tmp_path / "manifest.json").write_text("[]")
    with pytest.raises(NavsafeError, match=r"manifest.json: the JSON is a list, expected an object"):
        read_run(tmp_path)


def test_unknown_agent_options_are_named_and_known_ones_are_not(tmp_path):
    from navsafe.agents import load_agent

    with pytest.raises(NavsafeError) as err:
        load_agent("hydra", checkpoint=str(tmp_path), bogus="1")
    text = str(err.value)
    assert "does not take the option(s) bogus (it takes checkpoint," in text


@pytest.mark.parametrize("content, expected", [
    (b'token,category\n"abc,RB\n', r"cats\.csv: not a readable CSV"),
    (b"token,category\nabc,\xff\xfe\n", r"cats\.csv: not UTF-8 text \(byte \d+"),
    (b"", r"cats\.csv: empty category file"),
    (b"tok,cat\nabc,RB\n", r"cats\.csv: missing column\(s\) token, category \(found tok, cat\)"),
])
def test_a_category_csv_that_does_not_parse_names_the_file(tmp_path, content, expected):
    from navsafe.evaluate.categories import read_category_map

    path = tmp_path / "cats.csv"
    path.write_bytes(content)
    with pytest.raises(NavsafeError, match=expected):
        read_category_map(path)


def test_curate_import_of_a_file_that_is_not_utf8_names_it(tmp_path):
    db = _queue(tmp_path / "q.db")
    csv = tmp_path / "labels.csv"
    csv.write_bytes(b"token,category\ntok0,\xe9t\xe9\n")
    res = _invoke(["curate", "import", str(csv), "--db", str(db), "--curator", "ana"])
    assert res.exit_code == 1, res.output
    assert "labels.csv: not UTF-8 text" in res.output and "Traceback" not in res.output
