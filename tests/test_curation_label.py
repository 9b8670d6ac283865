"""``navsafe label``: the keyboard-driven labelling session, in a real pseudo-terminal and piped."""

from __future__ import annotations

import base64
import dataclasses
import hashlib
import os
import re
import select
import signal
import sqlite3
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from curation.categories import search_nhtsa
from curation.label_cli import inline_image_sequence, label_command
from curation.picture import item_picture, picture_title
from curation.queue import LabelQueue

pty = pytest.importorskip("pty")  # POSIX terminals only
termios = pytest.importorskip("termios")

#: ``navsafe label`` as the root CLI will have it (``python -m navsafe.cli`` has no ``__main__`` hook,
#: and the entry points may not be reinstalled yet): the root app with the command added.
WRAPPER = ("from navsafe.cli import build_app; "
           "build_app(extra={'label': 'curation.label_cli:label_command'})(prog_name='navsafe')")
ANSI = re.compile(r"\x1b(\[[0-9;?]*[ -/]*[@-~]|\][^\x07]*\x07|_[^\x1b]*\x1b\\)")
TOKENS = [f"tok{i:02d}" for i in range(4)]
#: the key script of the pseudo-terminal and piped sessions: label, unknown key, skip, undo, relabel, quit
SCRIPT = [("1", "labelled tok00 as RDBT (committed)"), ("x", "unknown key x"), ("s", "reason for skipping"),
          ("blurry camera\n", "skipped tok01"), ("u", "undid your label of tok00"), ("2", "labelled tok00 as YLLT"),
          ("q", "gave back")]

app = typer.Typer()
app.command("label")(label_command)


@app.callback()
def _root() -> None:
    """A group, so that ``label`` is a sub-command as under ``navsafe``."""


runner = CliRunner()


def make_queue(path: Path, tokens=TOKENS, **info) -> Path:
    q = LabelQueue.create(path, split="test", data_label="SYNTHETIC DATA (test)")
    q.enqueue([{"token": t, "log_name": f"log-{i // 2}", "rank": i, "pdms": 0.1 * i, "clip_pdms": 0.5,
                "ego_progress": 0.25 + 0.1 * i, **info} for i, t in enumerate(tokens)], split="test")
    q.close()
    return path


def outcome(db: Path) -> dict:
    """What a session leaves in the queue: per item its state and labels, and the skips."""
    with sqlite3.connect(db) as c:
        items = {r[0]: r[1:] for r in c.execute("SELECT token, state, curator, lease_expires, label, labeller, "
                                                "verifier, verdict, verify_label FROM items")}
        skips = sorted(c.execute("SELECT token, curator, reason FROM skips").fetchall())
        cats = c.execute("SELECT code, source FROM categories ORDER BY position").fetchall()
    return {"items": items, "skips": skips, "categories": cats}


def clean(text: str) -> str:
    return ANSI.sub("", text).replace("\r", "")


def child_env(columns: int = 160, lines: int = 50) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("OPENSCENE_DATA_ROOT", "TERM_PROGRAM", "KITTY_WINDOW_ID")}
    env.update(TERM="xterm", COLUMNS=str(columns), LINES=str(lines))
    return env


class PtySession:
    """The CLI in a real pseudo-terminal (``pty.fork``: the pty is its controlling terminal)."""

    def __init__(self, args: list[str], columns: int = 160, lines: int = 50) -> None:
        self.pid, self.fd = pty.fork()
        if self.pid == 0:  # the child
            # as a shell in a terminal starts it: Ctrl-C interrupts (a background job, e.g. a CI
            # run under `nohup ... &`, inherits SIGINT ignored, and Python then installs no handler)
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            os.chdir(Path(__file__).resolve().parents[1])
            os.execve(sys.executable, [sys.executable, "-c", WRAPPER, *args], child_env(columns, lines))
        self.raw = ""
        self.pos = 0
        self.initial_attrs = termios.tcgetattr(self.fd)

    def _read(self, timeout_s: float) -> bool:
        ready, _, _ = select.select([self.fd], [], [], timeout_s)
        if not ready:
            return True
        try:
            data = os.read(self.fd, 65536)
        except OSError:  # EIO: the child closed the terminal
            return False
        if not data:
            return False
        self.raw += data.decode(errors="replace")
        return True

    @property
    def screen(self) -> str:
        return clean(self.raw)

    def expect(self, text: str, timeout_s: float = 30.0) -> str:
        """Wait until ``text`` appears after the last match; returns the screen text up to it."""
        deadline = time.monotonic() + timeout_s
        while True:
            at = self.screen.find(text, self.pos)
            if at >= 0:
                before, self.pos = self.screen[self.pos:at], at + len(text)
                return before
            if time.monotonic() > deadline or not self._read(0.2):
                raise AssertionError(f"{text!r} not shown; screen so far:\n{self.screen[-3000:]}")

    def send(self, keys: str) -> None:
        os.write(self.fd, keys.encode())

    def wait(self, timeout_s: float = 30.0) -> int:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self._read(0.1)
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                while self._read(0.05):  # what is left in the terminal
                    if not select.select([self.fd], [], [], 0)[0]:
                        break
                return os.waitstatus_to_exitcode(status)
        os.kill(self.pid, 9)
        raise AssertionError(f"the session did not end; screen:\n{self.screen[-3000:]}")


@pytest.fixture(scope="module")
def pty_run(tmp_path_factory):
    """The key script played in a real pseudo-terminal: ``(screen text, db, rc, terminal attrs before, after)``."""
    db = make_queue(tmp_path_factory.mktemp("pty") / "q.db")
    s = PtySession(["label", "--db", str(db), "--curator", "alice"])
    try:
        s.expect("key> ")
        for keys, reply in SCRIPT:
            s.send(keys)
            s.expect(reply)
            if keys != "q" and not reply.startswith("reason"):
                s.expect("key> ")
        rc = s.wait()
        after = termios.tcgetattr(s.fd)
    finally:
        os.close(s.fd)
    return s.screen, db, rc, s.initial_attrs, after


def test_label_session_in_a_real_terminal(pty_run):
    screen, db, rc, before, after = pty_run
    assert rc == 0, screen[-2000:]
    first = screen.split("key> ")[0]
    assert "SYNTHETIC DATA (test)" in first and "curator alice" in first and "tok00" in first
    for key, code in (("1", "RDBT"), ("0", "YLD"), ("a", "none")):
        assert re.search(rf"(^|\s{{2,}}){key}\s+{code}\b", first, re.M), first
    assert "no picture: no data root" in first
    assert screen.count("labelled tok00 as RDBT (committed)") == 1
    assert "skipped tok01 (blurry camera)" in screen
    after_undo = screen.split("undid your label of tok00")[1]
    assert re.search(r"navsafe label · tok00", after_undo.split("key> ")[0])  # the undone item is shown again
    state = outcome(db)
    assert state["items"]["tok00"][:5] == ("labelled", None, None, "YLLT", "alice")
    assert state["items"]["tok01"][0] == "pending" and state["skips"] == [("tok01", "alice", "blurry camera")]
    assert all(v[0] in ("pending", "labelled") for v in state["items"].values())  # nothing left claimed
    assert all(v[1] is None and v[2] is None for v in state["items"].values())
    assert after[3] == before[3] and after[3] & termios.ICANON and after[3] & termios.ECHO  # terminal restored


def test_piped_keys_give_the_same_queue_as_the_terminal(pty_run, tmp_path: Path):
    _, pty_db, _, _, _ = pty_run
    db = make_queue(tmp_path / "q.db")
    keys = "".join(k if k.endswith("\n") else k + "\n" for k, _ in SCRIPT)
    result = runner.invoke(app, ["label", "--db", str(db), "--curator", "alice"], input=keys)
    assert result.exit_code == 0, result.output
    assert "\x1b[" not in result.output  # a log gets no cursor or colour codes
    assert "labelled tok00 as YLLT (committed)" in result.output
    assert outcome(db) == outcome(pty_db)


def test_ctrl_c_in_a_terminal_gives_back_and_restores_the_terminal(tmp_path: Path):
    db = make_queue(tmp_path / "q.db")
    s = PtySession(["label", "--db", str(db), "--curator", "alice"])
    try:
        s.expect("key> ")
        s.send("\x03")
        rc = s.wait()
        after = termios.tcgetattr(s.fd)
    finally:
        os.close(s.fd)
    assert rc == 130, s.screen[-2000:]
    assert "Traceback" not in s.screen
    assert all(v[0] == "pending" and v[1] is None for v in outcome(db)["items"].values())
    assert after[3] == s.initial_attrs[3]


def test_verify_confirms_or_disputes_without_showing_the_first_label(tmp_path: Path):
    db = make_queue(tmp_path / "q.db", tokens=TOKENS[:3])
    with LabelQueue.open(db) as q:
        q.claim("alice", n=2)
        q.submit("tok00", "alice", "RDBT")
        q.submit("tok01", "alice", "UNPL")
    result = runner.invoke(app, ["label", "--db", str(db), "--curator", "alice", "--verify"], input="q\n")
    assert result.exit_code == 0 and "nothing to verify" in result.output  # not one's own labels
    result = runner.invoke(app, ["label", "--db", str(db), "--curator", "bob", "--verify"], input="1\n3\n")
    assert result.exit_code == 0, result.output
    screens = result.output.split("key> ")[:2]
    for screen, label in zip(screens, ("RDBT", "UNPL")):
        assert "first label hidden" in screen and "mode verify" in screen
        outside_key_list = [line for line in screen.splitlines() if not re.match(r"^\s*\w\s+[A-Za-z0-9]+\s", line)]
        assert not any(label in line or "alice" in line for line in outside_key_list), screen
    assert "verified tok00 as RDBT" in result.output
    assert "disputed tok01: you chose EXR, the first label was UNPL" in result.output
    items = outcome(db)["items"]
    assert items["tok00"][0] == "verified" and items["tok00"][-3:] == ("bob", "verified", "RDBT")
    assert items["tok01"][0] == "disputed" and items["tok01"][3:] == ("UNPL", "alice", "bob", "disputed", "EXR")
    assert items["tok02"][0] == "pending"  # never labelled, so never offered for verification


def test_unknown_keys_change_nothing_and_keep_the_item(tmp_path: Path):
    db = make_queue(tmp_path / "q.db")
    before = outcome(db)
    result = runner.invoke(app, ["label", "--db", str(db), "--curator", "alice"], input="x\n%\nzz\n[A\nq\n")
    assert result.exit_code == 0, result.output
    out = result.output
    assert out.count("unknown key") == 4 and out.count("nothing changed") == 4
    assert out.count("navsafe label · ") == 1 and "labelled" not in out  # the same item throughout
    assert outcome(db) == before


def test_new_category_from_nhtsa_labels_the_item(tmp_path: Path):
    db = make_queue(tmp_path / "q.db", tokens=TOKENS[:2])
    query = "left turn across the path of oncoming traffic"
    top = search_nhtsa(query, top=5)
    keys = f"n\n{query}\n2\nnone\nn\n{query}\n2\nLTAP\nq\n"  # a refused code first, then a good one
    result = runner.invoke(app, ["label", "--db", str(db), "--curator", "alice"], input=keys)
    assert result.exit_code == 0, result.output
    out = result.output
    for m in top:
        assert f"NHTSA {m.number:>2}  {m.name}" in out
    assert "refused: category code 'none'" in out
    assert "labelled tok00 as LTAP (committed)" in out
    with LabelQueue.open(db) as q:
        cat = q.category("LTAP")
        assert cat.source == "nhtsa" and cat.nhtsa == (top[1].number,) and cat.name == top[1].name
        assert q.item("tok00").label == "LTAP" and q.item("tok00").labeller == "alice"
        assert q.item("tok01").state == "pending"
    next_screen = out.split("labelled tok00 as LTAP")[1]
    assert re.search(r"(^|\s{2,})a\s+LTAP\s", next_screen, re.M) and re.search(r"(^|\s{2,})b\s+none\s", next_screen, re.M)


@pytest.fixture(scope="module")
def tiny_world(tmp_path_factory) -> Path:
    """One short synthetic log (no split filtering: the pictures need frames, not NAVSIM's selection)."""
    from navsafe.world.generate import Preset, generate_world

    root = tmp_path_factory.mktemp("world") / "world"
    generate_world(root, Preset("label-test", 0, 1, 0, 0, camera_px=(96, 54), max_clip_s=8.0), seed=3,
                   split_filter=False)
    return root


def test_pictures_from_the_world_and_a_missing_sensor_file(tiny_world: Path, tmp_path: Path):
    from navsafe.data.loader import SceneLoader
    from navsafe.data.scene_filter import SceneFilter

    loader = SceneLoader(tiny_world, "test", SceneFilter(frame_interval=1, has_route=False))
    good, bad = loader.tokens()[:2]
    cam = loader.frame_dicts(bad)[loader.scene_filter.num_history_frames - 1]["cams"]["CAM_F0"]["data_path"]
    (tiny_world / "sensor_blobs" / "test" / cam).unlink()
    planner = [[2.0 * (k + 1), 0.1 * k, 0.0] for k in range(8)]
    q = LabelQueue.create(tmp_path / "q.db", split="test", data_label="SYNTHETIC DATA (test)")
    q.enqueue([{"token": good, "log_name": loader.log_of(good), "rank": 0, "pdms": 0.3, "planner_poses": planner,
                "planners": ["cv"]},
               {"token": bad, "log_name": loader.log_of(bad), "rank": 1, "pdms": 0.4}], split="test")
    q.close()
    pics = tmp_path / "pics"
    result = runner.invoke(app, ["label", "--db", str(tmp_path / "q.db"), "--curator", "alice", "--data-root",
                                 str(tiny_world), "--pictures", str(pics)], input="1\n2\n")
    assert result.exit_code == 0, result.output
    png = pics / f"{good}.png"
    assert f"picture {png}" in result.output
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    from PIL import Image

    with Image.open(png) as img:
        assert img.size[0] > 1000 and img.size[1] > 500  # BEV and camera side by side
    assert re.search(r"picture unavailable: .*cannot read camera image", result.output)
    assert "labelled " + bad + " as YLLT (committed)" in result.output  # labelling went on
    assert "queue empty" in result.output
    assert sorted(p.name for p in pics.iterdir()) == [png.name]  # no temporary file left, none for the bad one
    with LabelQueue.open(tmp_path / "q.db") as q2:
        item = q2.item(good)
        assert {q2.item(t).label for t in (good, bad)} == {"RDBT", "YLLT"}
    mtime = png.stat().st_mtime_ns
    assert item_picture(loader, item, pics, None) == png and png.stat().st_mtime_ns == mtime  # reused
    assert "planner trajectory not recorded" in picture_title(dataclasses.replace(item, info={}), False)
    assert "not recorded" not in picture_title(item, True) and f"{item.token}" in picture_title(item, True)
    iterm = inline_image_sequence(png, {"TERM_PROGRAM": "iTerm.app"})
    kitty = inline_image_sequence(png, {"TERM": "xterm-kitty"})
    assert iterm.startswith("\x1b]1337;File=inline=1;") and f"size={len(data)}" in iterm
    n_chunks = -(-len(base64.b64encode(data)) // 4096)
    assert kitty.startswith("\x1b_Ga=T,f=100,") and kitty.count("\x1b_G") == n_chunks and "m=0;" in kitty
    assert inline_image_sequence(png, {"TERM": "xterm-256color"}) is None


@pytest.mark.parametrize("kind", ["random", "sqlite-corrupt", "foreign-sqlite"])
def test_a_file_that_is_no_queue_is_refused_in_one_line_and_left_as_it_is(tmp_path: Path, kind: str):
    db = tmp_path / "q.db"
    rng = np.random.default_rng(0)
    if kind == "random":
        db.write_bytes(rng.bytes(8192))
    elif kind == "sqlite-corrupt":
        db.write_bytes(b"SQLite format 3\x00" + rng.bytes(8192))
    else:
        with sqlite3.connect(db) as c:
            c.execute("CREATE TABLE meta (key TEXT, value TEXT)")
            c.execute("INSERT INTO meta VALUES ('app', 'something-else')")
        c.close()
    digest = hashlib.sha256(db.read_bytes()).hexdigest()
    result = runner.invoke(app, ["label", "--db", str(db), "--curator", "alice"], input="1\nq\n")
    assert result.exit_code == 1
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "not a label queue" in lines[0], result.output
    assert hashlib.sha256(db.read_bytes()).hexdigest() == digest
    assert sorted(p.name for p in tmp_path.iterdir()) == ["q.db"]  # no -wal / -shm beside it



def test_an_80_by_24_terminal_holds_the_whole_screen_and_no_word_breaks(tmp_path: Path):
    db = make_queue(tmp_path / "q.db")
    s = PtySession(["label", "--db", str(db), "--curator", "alice"], columns=80, lines=24)
    try:
        first = s.expect("key> ")
        s.send("q")
        s.wait()
    finally:
        os.close(s.fd)
    lines = [line.rstrip() for line in first.split("\n") if line.strip()]
    rows = sum(-(-len(line) // 80) for line in lines)  # a long path wraps onto the next row
    assert rows <= 22, "\n".join(lines)  # the title stays on screen, with the prompt below
    assert "navsafe label · tok00" in lines[0]
    # every word of the key help whole: the command help is as written
    for what in ("undo your last label or verdict", "new category from the NHTSA typology", "what each category means"):
        assert what in first.replace("\n", " "), first


def test_left_counts_what_is_left_for_the_curator_and_undo_adds_one_back(tmp_path: Path):
    db = make_queue(tmp_path / "q.db")
    result = runner.invoke(app, ["label", "--db", str(db), "--curator", "alice"], input="1\nu\nq\n")
    assert result.exit_code == 0, result.output
    left = [int(n) for n in re.findall(r"left (\d+) pending", result.output)]
    assert left == [3, 2, 3], result.output  # 4 items: 3 besides the one shown; one labelled; undone


def test_question_mark_shows_the_definitions_and_p_without_a_display_says_so(tmp_path: Path, monkeypatch):
    from curation.label_cli import no_display_reason, open_in_viewer

    db = make_queue(tmp_path / "q.db")
    result = runner.invoke(app, ["label", "--db", str(db), "--curator", "alice"], input="?\nq\n")
    assert result.exit_code == 0 and "RDBT: Roundabout. Entering, circulating in or leaving a roundabout" in result.output
    assert "unknown key" not in result.output
    if sys.platform.startswith("linux"):
        assert no_display_reason({}) == "no display here (DISPLAY and WAYLAND_DISPLAY are unset)"
        monkeypatch.delenv("DISPLAY", raising=False)
        monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
        assert open_in_viewer(tmp_path / "q.db") is False  # nothing is started, nothing is claimed
