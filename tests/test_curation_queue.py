"""The label queue: states, leases, undo, verification, kappa, migrations, refusals, and its
reliability (kill -9 at random points, concurrent curators)."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from curation.categories import builtin_categories, category_from_nhtsa, search_nhtsa
from curation.queue import (
    CLAIMED,
    DISPUTED,
    LABELLED,
    MIGRATIONS,
    PENDING,
    SCHEMA_VERSION,
    VERIFIED,
    LabelQueue,
    QueueError,
    agreement,
)

ROOT = Path(__file__).resolve().parents[1]


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def make_queue(tmp_path: Path, n: int = 10, clock=time.time, name: str = "q.db") -> LabelQueue:
    q = LabelQueue.create(tmp_path / name, "test", "SYNTHETIC DATA (test)", clock=clock)
    q.enqueue([{"token": f"t{i:04d}", "log_name": f"log{i // 3}", "rank": i, "pdms": i / n} for i in range(n)], "test")
    return q


def test_categories_are_the_ten_with_codes_and_nhtsa_links():
    cats = builtin_categories()
    assert [c.code for c in cats] == ["RDBT", "YLLT", "EXR", "UNPL", "ENR", "UNTS", "OTLC", "NLA", "BWTH", "YLD"]
    assert all(c.definition and c.nhtsa and all(1 <= n <= 37 for n in c.nhtsa) for c in cats)
    top = search_nhtsa("left turn across oncoming traffic", 3)
    assert {m.number for m in top[:2]} == {27, 29}  # the two left-turn-across-path scenarios
    assert search_nhtsa("lane change")[0].number == 18
    assert category_from_nhtsa(29, "LTAP").nhtsa == (29,)
    with pytest.raises(ValueError, match="1-37"):
        category_from_nhtsa(38, "XX")
    with pytest.raises(ValueError, match="capital"):
        category_from_nhtsa(29, "ltap")


def test_claims_come_weakest_first_and_labels_commit(tmp_path):
    q = make_queue(tmp_path)
    items = q.claim("alice", 3)
    assert [it.token for it in items] == ["t0000", "t0001", "t0002"]
    assert [it.token for it in q.claim("bob", 2)] == ["t0003", "t0004"]
    # claiming again returns what one already holds first
    assert [it.token for it in q.claim("alice", 1)] == ["t0000"]
    it = q.submit("t0000", "alice", "RDBT")
    assert (it.state, it.label, it.labeller) == (LABELLED, "RDBT", "alice")
    with pytest.raises(QueueError, match="claimed by bob"):
        q.submit("t0003", "alice", "RDBT")
    with pytest.raises(QueueError, match="unknown category"):
        q.submit("t0001", "alice", "XYZ")
    assert q.item("t0001").state == CLAIMED  # the refused label changed nothing
    st = q.status()
    assert st["states"][LABELLED] == 1 and st["curators"]["alice"]["labels"] == 1 and st["categories"]["RDBT"] == 1


def test_expired_leases_return_items(tmp_path):
    clock = Clock()
    q = make_queue(tmp_path, clock=clock)
    q.claim("alice", 2, lease_s=60)
    clock.t += 61
    assert q.status()["states"][CLAIMED] == 0  # returned at the next status call
    assert [it.token for it in q.claim("bob", 1)] == ["t0000"]
    # alice's late label is refused now that bob holds the item; her other one is still hers to give
    with pytest.raises(QueueError, match="claimed by bob"):
        q.submit("t0000", "alice", "RDBT")
    assert q.submit("t0001", "alice", "YLD").state == LABELLED
    actions = [a["action"] for a in q.audit()]
    assert actions.count("lease_expired") == 2


def test_skip_undo_and_audit(tmp_path):
    q = make_queue(tmp_path)
    q.claim("alice", 2)
    q.skip("t0000", "alice", "camera dark")
    assert q.item("t0000").state == PENDING
    assert "t0000" not in [it.token for it in q.claim("alice", 5)]  # not offered to her again
    assert "t0000" in [it.token for it in q.claim("bob", 1)]
    q.submit("t0001", "alice", "EXR")
    q.submit("t0002", "alice", "ENR")
    undone = q.undo("alice")
    assert (undone.token, undone.state, undone.label, undone.curator) == ("t0002", CLAIMED, None, "alice")
    assert q.undo("alice").token == "t0001"  # the one before
    with pytest.raises(QueueError, match="no label"):
        q.undo("alice")
    q.submit("t0001", "alice", "OTLC")
    assert q.item("t0001").label == "OTLC"
    rows = [a for a in q.audit() if a["token"] == "t0001"]
    assert [(a["action"], a["old_label"], a["new_label"]) for a in rows] == [
        ("claim", None, None), ("label", None, "EXR"), ("undo", "EXR", None), ("label", None, "OTLC")]


def test_verification_and_kappa_by_hand(tmp_path):
    q = make_queue(tmp_path, n=8)
    first = ["RDBT", "RDBT", "YLD", "YLD", "none", "none", "RDBT", "YLD"]
    second = ["RDBT", "YLD", "YLD", "YLD", "none", "RDBT", "RDBT", "YLD"]
    for it, code in zip(q.claim("alice", 8), first):
        q.submit(it.token, "alice", code)
    with pytest.raises(QueueError, match="second curator"):
        q.verify("t0000", "alice", "RDBT")
    for it, code in zip(q.claim_verification("bob", 8), second):
        q.verify(it.token, "bob", code)
    assert q.item("t0000").state == VERIFIED and q.item("t0001").state == DISPUTED
    ag = agreement(q)
    # overall: p_o = 6/8; marginals alice (3 RDBT, 3 YLD, 2 none), bob (3, 4, 1):
    # p_e = (3*3 + 3*4 + 2*1) / 64 = 23/64; kappa = (48/64 - 23/64) / (41/64) = 25/41
    assert ag["pairs"] == 8 and ag["agreeing"] == 6
    assert ag["kappa"] == pytest.approx(25 / 41)
    # RDBT vs rest: a = [1,1,0,0,0,0,1,0], b = [1,0,0,0,0,1,1,0]: p_o = 6/8, p_e = (3*3 + 5*5)/64 = 34/64
    assert ag["per_category"]["RDBT"]["kappa"] == pytest.approx((48 - 34) / (64 - 34))
    # bob can take his verdict back
    assert q.undo("bob").state == "checking"


def test_new_categories_are_offered_and_refused_twice(tmp_path):
    q = make_queue(tmp_path)
    q.add_category(category_from_nhtsa(29, "LTAP"), "alice")
    assert [c.code for c in q.categories()][-2:] == ["LTAP", "none"]
    q.claim("alice", 1)
    assert q.submit("t0000", "alice", "LTAP").label == "LTAP"
    with pytest.raises(QueueError, match="already"):
        q.add_category(category_from_nhtsa(29, "LTAP"), "bob")


def test_enqueue_of_another_split_is_refused_whole(tmp_path):
    q = make_queue(tmp_path)
    with pytest.raises(QueueError, match="split 'test'.*split 'trainval'"):
        q.enqueue([{"token": "x", "log_name": "l", "rank": 0}], "trainval")
    assert len(q.items()) == 10


def test_foreign_corrupt_and_newer_files_are_refused_unchanged(tmp_path):
    junk = tmp_path / "junk.db"
    junk.write_bytes(np.random.default_rng(0).bytes(4096))
    other = tmp_path / "other.db"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE t (x)")
    con.commit()
    con.close()
    broken = tmp_path / "broken.db"
    make_queue(tmp_path, name="broken.db").close()
    data = bytearray(broken.read_bytes())
    data[100:4096] = b"\xff" * (4096 - 100)  # the schema page overwritten
    broken.write_bytes(bytes(data))
    for path, msg in ((junk, "not an SQLite"), (other, "something else"), (broken, "corrupt"),
                      (tmp_path / "none.db", "no such label queue")):
        before = path.read_bytes() if path.exists() else None
        with pytest.raises(QueueError, match=msg) as exc:
            LabelQueue.open(path)
        assert "\n" not in str(exc.value)
        assert (path.read_bytes() if path.exists() else None) == before
    newer = make_queue(tmp_path, name="newer.db")
    newer._conn.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
    newer.close()
    with pytest.raises(QueueError, match="newer"):
        LabelQueue.open(tmp_path / "newer.db")


def test_a_version_1_file_is_migrated(tmp_path):
    path = tmp_path / "v1.db"
    con = sqlite3.connect(path, isolation_level=None)
    for stmt in MIGRATIONS[1]:
        con.execute(stmt)
    con.executemany("INSERT INTO meta VALUES (?, ?)", [("app", "navsafe-curation-queue"), ("schema_version", "1"),
                                                       ("split", "test"), ("data_label", "real"), ("target", "0")])
    con.execute("INSERT INTO categories VALUES ('none', 'none', 'x', '[]', 'builtin', NULL, NULL, 0)")
    con.execute("INSERT INTO items (token, log_name, rank, state, info, queued_at) VALUES ('a', 'l', 0, 'pending', '{}', 0)")
    con.close()
    q = LabelQueue.open(path)
    assert q.meta("schema_version") == str(SCHEMA_VERSION)
    assert q.item("a").priority == 0.0
    assert q.prioritise(["a"], 5.0) == 1 and q.item("a").priority == 5.0
    assert any(a["action"] == "migrate" for a in q.audit())


# ------------------------------------------------------------------------- reliability
LABELLER = """
import sys
from curation.queue import LabelQueue
q = LabelQueue.open(sys.argv[1])
print("ready", flush=True)
while True:
    items = q.claim(sys.argv[2], 2, lease_s=0.3)
    if not items:
        break
    for it in items:
        q.submit(it.token, sys.argv[2], "RDBT")
        sys.stdout.write(f"committed {it.token}\\n")
        sys.stdout.flush()
"""


def test_kill_9_at_100_random_points_loses_no_committed_label(tmp_path):
    q = make_queue(tmp_path, n=3000)
    q.close()
    db = tmp_path / "q.db"
    script = tmp_path / "labeller.py"
    script.write_text(LABELLER)
    rng = np.random.default_rng(0)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    committed: set[str] = set()
    for i in range(100):
        proc = subprocess.Popen([sys.executable, str(script), str(db), f"c{i % 4}"], stdout=subprocess.PIPE, env=env,
                                text=True)
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(float(rng.uniform(0.0, 0.03)))
        proc.send_signal(signal.SIGKILL)
        out, _ = proc.communicate()
        # only whole lines: a kill may cut the last one short (that label may be committed or not)
        complete = out.split("\n")[:-1]
        committed |= {line.split()[1] for line in complete if line.startswith("committed ") and len(line.split()) == 2}
    time.sleep(0.35)  # every lease of the killed labellers has run out
    with LabelQueue.open(db) as q:
        assert q._conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        labelled = {it.token for it in q.items([LABELLED])}
        assert committed <= labelled  # 0 committed labels lost
        st = q.status()
        assert st["states"][CLAIMED] == 0  # nothing stuck
        assert len(committed) > 50  # the kills did land while labelling
        # every labelled item has exactly one label row in the audit
        labels = [a["token"] for a in q.audit() if a["action"] == "label"]
        assert len(labels) == len(set(labels)) == len(labelled)


def _curator(args):
    db, name = args
    q = LabelQueue.open(db)
    mine = []
    while True:
        items = q.claim(name, 5)
        if not items:
            break
        for it in items:
            q.submit(it.token, name, "YLD")
            mine.append(it.token)
    q.close()
    return mine


def test_8_concurrent_curators_over_1000_items_never_share_one(tmp_path):
    make_queue(tmp_path, n=1000).close()
    db = str(tmp_path / "q.db")
    with mp.get_context("spawn").Pool(8) as pool:
        per = pool.map(_curator, [(db, f"c{i}") for i in range(8)])
    everything = [t for mine in per for t in mine]
    assert len(everything) == len(set(everything)) == 1000
    with LabelQueue.open(db) as q:
        claims = [a["token"] for a in q.audit() if a["action"] == "claim"]
        assert len(claims) == len(set(claims)) == 1000  # no item was ever claimed twice
        assert q.status()["states"][LABELLED] == 1000
        assert sum(1 for mine in per if mine) >= 2  # they did run side by side
