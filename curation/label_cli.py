"""``navsafe label``: the keyboard-driven labelling session over a label queue (:mod:`curation.queue`).

One screen per item (a frame of the queue), one key per answer. On a terminal the keys are read
one at a time without Enter (cbreak mode, restored on every way out); otherwise one key per line,
so a script can pipe them (``printf '1\\ns\\nno camera\\nq\\n' | navsafe label ...``). Output is plain
lines, readable in a log. The picture of the next item is drawn in the background while the
curator looks at the current one (:class:`curation.picture.Prefetcher`).
"""

from __future__ import annotations

import base64
import os
import shutil
import string
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path

import typer
from rich import box
from rich.table import Table

from curation.categories import NONE_CODE, Category, category_from_nhtsa, search_nhtsa
from curation.picture import Picture, Prefetcher
from curation.queue import CHECKING, CLAIMED, LabelQueue, QueueError
from navsafe.clikit import DataRootOption, console, domain_errors, one_line, styled
from navsafe.safe_text import terminal

#: Command keys; every other key of :data:`CATEGORY_KEYS` chooses a category.
COMMAND_KEYS: dict[str, str] = {"s": "skip (asks a reason)", "u": "undo your last label or verdict",
                                "n": "new category from the NHTSA typology", "p": "open the picture",
                                "?": "what each category means", "q": "quit (gives back the items you hold)"}
#: Category keys in order: 1-9, 0 for the first ten categories, then letters that are no command.
CATEGORY_KEYS: tuple[str, ...] = tuple("1234567890") + tuple(c for c in string.ascii_lowercase if c not in COMMAND_KEYS)
SUBSCORES: tuple[tuple[str, str], ...] = (
    ("no_at_fault_collisions", "NC"), ("drivable_area_compliance", "DAC"), ("ego_progress", "EP"),
    ("time_to_collision_within_bound", "TTC"), ("comfort", "C"), ("driving_direction_compliance", "DDC"))
QUIT_KEYS = ("q", "\x04")  # q, Ctrl-D on a terminal in cbreak mode
PICTURE_WAIT_S = 60.0


def category_keys(categories: list[Category]) -> dict[str, Category]:
    """``key -> category`` for the queue's categories, in their order (those beyond the keys get none)."""
    return dict(zip(CATEGORY_KEYS, categories))


# ----------------------------------------------------------------------------------------- input
class KeyReader:
    """Keys and lines from ``stream`` (default stdin): single keys without Enter on a terminal, one
    key per line otherwise. ``None`` means end of input.

    Use it as a context manager: on a terminal it holds cbreak mode (no Enter, no echo; Ctrl-C
    still interrupts and output keeps its line ends) from entry to exit, whatever ends the block,
    so no key typed ahead is lost between two reads; a line (a skip reason) is read in the
    terminal's own mode, echoed."""

    def __init__(self, stream=None) -> None:
        self.stream = stream if stream is not None else sys.stdin
        try:
            self.is_tty = self.stream.isatty()
        except (AttributeError, ValueError):
            self.is_tty = False
        self._pending = ""  # typed ahead on a terminal: read with a key, not yet used
        self._saved: list | None = None

    def __enter__(self) -> KeyReader:
        if self.is_tty:
            import termios
            import tty

            fd = self.stream.fileno()
            self._saved = termios.tcgetattr(fd)
            tty.setcbreak(fd, termios.TCSANOW)  # TCSANOW: what was typed already is kept, not flushed
        return self

    def __exit__(self, *exc: object) -> None:
        if self._saved is not None:
            import termios

            termios.tcsetattr(self.stream.fileno(), termios.TCSADRAIN, self._saved)
            self._saved = None

    def key(self) -> str | None:
        if not self.is_tty:
            while True:
                line = self.stream.readline()
                if not line:
                    return None
                key = line.strip()
                if key:
                    return key.lower() if len(key) == 1 else key
        if not self._pending:
            data = os.read(self.stream.fileno(), 64)
            if not data:
                return None
            text = data.decode(errors="replace")
            if text.startswith("\x1b"):  # an arrow or function key: one unknown key, not several
                return text
            self._pending = text
        key, self._pending = self._pending[0], self._pending[1:]
        return key.lower()

    def line(self) -> str | None:
        """One line (without its newline); ``None`` at end of input."""
        if not self.is_tty:
            line = self.stream.readline()
            return None if not line else line.rstrip("\r\n")
        import termios
        import tty

        fd = self.stream.fileno()
        buf = self._pending
        if self._saved is not None:
            termios.tcsetattr(fd, termios.TCSANOW, self._saved)  # the terminal's line mode, echoed
        try:
            while "\n" not in buf:
                data = os.read(fd, 4096)  # the terminal hands over whole lines
                if not data:
                    if not buf:
                        return None
                    break
                buf += data.decode(errors="replace")
        finally:
            if self._saved is not None:
                tty.setcbreak(fd, termios.TCSANOW)
        line, _, self._pending = buf.partition("\n")
        return line.rstrip("\r")


# ---------------------------------------------------------------------------------------- output
def inline_image_sequence(path: Path, env: Mapping[str, str]) -> str | None:
    """The escape sequence that shows the PNG at ``path`` inline on terminals with an image protocol
    (iTerm2's ``OSC 1337`` for iTerm2 / WezTerm, kitty's graphics protocol for kitty / Ghostty,
    detected from ``TERM_PROGRAM`` and ``TERM``); None for any other terminal."""
    program, term = env.get("TERM_PROGRAM", ""), env.get("TERM", "")
    iterm = program in ("iTerm.app", "WezTerm")
    kitty = term in ("xterm-kitty", "xterm-ghostty") or program.lower() in ("kitty", "ghostty")
    if not (iterm or kitty):
        return None
    data = Path(path).read_bytes()
    b64 = base64.b64encode(data).decode("ascii")
    if iterm:
        return f"\x1b]1337;File=inline=1;size={len(data)};width=100%;preserveAspectRatio=1:{b64}\x07\n"
    chunks = [b64[i : i + 4096] for i in range(0, len(b64), 4096)] or [""]
    parts = []
    for i, chunk in enumerate(chunks):
        more = int(i < len(chunks) - 1)
        parts.append(f"\x1b_G{'a=T,f=100,' if i == 0 else ''}m={more};{chunk}\x1b\\")
    return "".join(parts) + "\n"


def no_display_reason(env: Mapping[str, str] | None = None) -> str | None:
    """Why no picture can be shown in a window here (Linux without ``DISPLAY`` / ``WAYLAND_DISPLAY``,
    or no viewer program), or None."""
    env = os.environ if env is None else env
    if sys.platform != "darwin" and not sys.platform.startswith("win") and not (env.get("DISPLAY")
                                                                               or env.get("WAYLAND_DISPLAY")):
        return "no display here (DISPLAY and WAYLAND_DISPLAY are unset)"
    if shutil.which("open" if sys.platform == "darwin" else "xdg-open") is None:
        return "no system viewer (xdg-open / open)"
    return None


def open_in_viewer(path: Path) -> bool:
    """Open ``path`` with the system viewer (``open`` on macOS, else ``xdg-open``), not waiting for
    it; False (and nothing else) when there is no display, no viewer, or it cannot start."""
    opener = shutil.which("open" if sys.platform == "darwin" else "xdg-open")
    if opener is None or no_display_reason() is not None:
        return False
    try:
        subprocess.Popen([opener, str(path)], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True)
    except OSError:
        return False
    return True


def _fmt(value: object) -> str:
    return f"{float(value):.2f}" if isinstance(value, (int, float)) and not isinstance(value, bool) else "-"


def _say(*parts: str | tuple[str, str]) -> None:
    console.print(styled(*parts), soft_wrap=True)


# --------------------------------------------------------------------------------------- session
class LabelSession:
    """One curator's session over a queue (see :func:`label_command`)."""

    def __init__(self, queue: LabelQueue, curator: str, verify: bool, lease_s: float, keys: KeyReader,
                 prefetcher: Prefetcher | None, no_picture_reason: str, open_viewer: bool) -> None:
        self.queue = queue
        self.curator = curator
        self.verify = verify
        self.lease_s = lease_s
        self.keys = keys
        self.prefetcher = prefetcher
        self.no_picture_reason = no_picture_reason
        self.open_viewer = open_viewer
        self.answered = 0
        data_label = queue.meta("data_label")
        self.synthetic_label = data_label if data_label.upper().startswith("SYNTHETIC") else None

    # ------------------------------------------------------------------ loop
    def run(self) -> None:
        """Items until the queue is empty or the curator quits; items held are given back at the end,
        however it ends."""
        show_next: str | None = None  # a token to show first (the one an undo gave back)
        try:
            while True:
                claim = self.queue.claim_verification if self.verify else self.queue.claim
                items = claim(self.curator, n=2, lease_s=self.lease_s)  # this one and the next: prefetch
                current = None
                if show_next is not None:
                    it = self.queue.item(show_next)
                    if self._holds(it):
                        current = it
                    show_next = None
                if current is None and not items:
                    self._empty()
                    return
                current = current or items[0]
                ahead = [it for it in items if it.token != current.token][:1]
                if self.prefetcher is not None:
                    for it in (current, *ahead):
                        self.prefetcher.submit(it)
                self._show(current)
                outcome = self._answer(current)
                if outcome == "quit":
                    return
                if isinstance(outcome, tuple):  # ("show", token)
                    show_next = outcome[1]
        finally:
            self._give_back()

    def _holds(self, item) -> bool:
        return (item.state == CLAIMED and item.curator == self.curator) or (
            item.state == CHECKING and item.verifier == self.curator)

    def _give_back(self) -> None:
        held = [it for it in self.queue.items([CLAIMED, CHECKING]) if self._holds(it)]
        for it in held:
            self.queue.release(it.token, self.curator)
        if held:
            _say(f"gave back {len(held)} held item{'s' if len(held) != 1 else ''} "
                 f"({', '.join(it.token for it in held)}); {self.answered} answered this session")
        else:
            _say(f"{self.answered} answered this session; no item held")

    def _empty(self) -> None:
        if self.verify:
            _say(("nothing to verify: ", "bold"), f"no labelled item awaits a second curator other than "
                 f"{self.curator} in {self.queue.path}")
        else:
            _say(("queue empty: ", "bold"), f"no pending item for {self.curator} in {self.queue.path}")

    # ------------------------------------------------------------------ screen
    def _show(self, item) -> None:
        status = self.queue.status()
        states = status["states"]
        mode = "verify (second opinion)" if self.verify else "label"
        # what is left for this curator: the queue's waiting items and those held (claimed ahead for
        # the picture prefetch, or given back by an undo), not the one on screen
        held = sum(1 for it in self.queue.items([CLAIMED, CHECKING]) if self._holds(it) and it.token != item.token)
        left = (f"{states['labelled'] + held} labelled awaiting a second opinion" if self.verify
                else f"{states['pending'] + held} pending")
        _say(("──── ", "dim"), ("navsafe label · ", "bold"), (item.token, "bold"), (" " + "─" * 40, "dim"))
        _say(("queue ", "dim"), str(self.queue.path), ("  curator ", "dim"), self.curator, ("  mode ", "dim"), mode,
             ("  left ", "dim"), left)
        if self.synthetic_label:
            _say((self.synthetic_label, "bold yellow"))
        _say(("clip ", "dim"), item.log_name, ("  token ", "dim"), (item.token, "bold"), ("  rank ", "dim"),
             str(item.rank))
        info = item.info
        planners = info.get("planners")
        who = f" ({', '.join(map(str, planners))})" if isinstance(planners, list) and planners else ""
        line: list[str | tuple[str, str]] = [("planner PDMS ", "dim"), (_fmt(info.get("pdms")), "bold"), who,
                                             ("  clip PDMS ", "dim"), _fmt(info.get("clip_pdms"))]
        if info.get("difficulty") is not None:
            line += [("  difficulty ", "dim"), _fmt(info.get("difficulty")),
                     (" (share of the vocabulary reaching PDMS 0.8)", "dim")]
        _say(*line)
        table = Table(box=box.SIMPLE, show_edge=False, pad_edge=False)
        for _, short in SUBSCORES:
            table.add_column(short, justify="right")
        table.add_row(*(_fmt(info.get(key)) for key, _ in SUBSCORES))
        console.print(table)
        if self.verify and item.state == CHECKING:
            _say(("first label hidden", "bold"), " (so it cannot anchor yours): choose the category you see")
        self._show_picture(item)
        self._show_keys()

    def _picture(self, item) -> Picture:
        if self.prefetcher is None:
            return Picture(error=self.no_picture_reason)
        return self.prefetcher.get(item, timeout_s=PICTURE_WAIT_S)

    def _show_picture(self, item) -> None:
        picture = self._picture(item)
        if picture.path is None:
            label = "no picture: " if self.prefetcher is None else "picture unavailable: "
            _say((label, "yellow"), picture.error or "?")
            return
        _say(("picture ", "dim"), str(picture.path))
        if console.is_terminal:
            try:
                seq = inline_image_sequence(picture.path, os.environ)
            except OSError:
                seq = None
            if seq:
                console.file.write(seq)
                console.file.flush()
        if self.open_viewer:
            open_in_viewer(picture.path)

    def _show_keys(self) -> None:
        """The keys in a grid that wraps at words: categories in two columns (so 80 x 24 holds the
        screen), then the commands."""
        cats = self.queue.categories()
        keyed = list(category_keys(cats).items())
        half = (len(keyed) + 1) // 2
        grid = Table.grid(padding=(0, 2), expand=False)
        for _ in range(2):
            grid.add_column(no_wrap=True, style="bold cyan")
            grid.add_column(no_wrap=True)
            grid.add_column(overflow="fold")

        def cells(i: int) -> list:
            if i >= len(keyed):
                return ["", "", ""]
            key, cat = keyed[i]
            return [key, terminal(cat.code), terminal(cat.name) if cat.code != NONE_CODE else "none (not safety-critical)"]

        for i in range(half):
            grid.add_row(*cells(i), *cells(i + half))
        console.print(grid)
        unkeyed = cats[len(keyed):]
        if unkeyed:
            _say(("  (no key: ", "dim"), ", ".join(c.code for c in unkeyed), (")", "dim"))
        commands = Table.grid(padding=(0, 1), expand=False)
        commands.add_column(no_wrap=True, style="bold magenta")
        commands.add_column(overflow="fold")
        commands.add_column(no_wrap=True, style="bold magenta")
        commands.add_column(overflow="fold")
        items = list(COMMAND_KEYS.items())
        for i in range(0, len(items), 2):
            pair = items[i:i + 2] + [("", "")] * (2 - len(items[i:i + 2]))
            commands.add_row(pair[0][0], pair[0][1], pair[1][0], pair[1][1])
        console.print(commands)

    def _show_definitions(self) -> None:
        for key, cat in category_keys(self.queue.categories()).items():
            definition = getattr(cat, "definition", "") or "(no definition)"
            _say("  ", (key, "bold cyan"), f"  {terminal(cat.code)}: ", (terminal(cat.name), "bold"),
                 f". {terminal(definition)}")

    # ------------------------------------------------------------------ answers
    def _prompt(self, text: str) -> None:
        console.print(styled((text, "bold")), end="")
        console.file.flush()

    def _read_key(self) -> str | None:
        self._prompt("key> ")
        key = self.keys.key()
        printable = key if key is not None and key.isprintable() else repr(key) if key is not None else "(end of input)"
        console.print(printable)
        return key

    def _read_line(self, prompt: str) -> str | None:
        self._prompt(prompt)
        line = self.keys.line()
        if not self.keys.is_tty:  # a terminal echoes what is typed; a log shows it here
            console.print(line if line is not None else "(end of input)")
        return line

    def _answer(self, item) -> str | tuple[str, str]:
        """Keys until one moves on: ``"next"``, ``"quit"`` or ``("show", token)`` (after an undo)."""
        while True:
            key = self._read_key()
            if key is None or key in QUIT_KEYS:
                return "quit"
            keyed = category_keys(self.queue.categories())
            try:
                if key in keyed:
                    self._choose(item, keyed[key])
                    return "next"
                if key == "s":
                    if self._skip(item):
                        return "next"
                    continue
                if key == "u":
                    undone = self.queue.undo(self.curator)
                    _say(("undid ", "bold"), f"your {'verdict' if undone.state == CHECKING else 'label'} of "
                         f"{undone.token}; it is shown again (committed)")
                    return ("show", undone.token)
                if key == "n":
                    if self._new_category(item):
                        return "next"
                    continue
                if key == "p":
                    self._open_picture(item)
                    continue
                if key == "?":
                    self._show_definitions()
                    continue
            except QueueError as exc:
                _say(("refused: ", "bold red"), one_line(exc))
                if key in keyed or key == "s":  # the item may be no longer ours: claim afresh
                    return "next"
                continue
            shown = key if key.isprintable() else repr(key)
            _say(("unknown key ", "yellow"), shown, f": nothing changed; the keys listed choose a category "
                 f"({' '.join(keyed)}), {' '.join(COMMAND_KEYS)} are commands")

    def _choose(self, item, cat: Category) -> None:
        if item.state == CHECKING:
            done = self.queue.verify(item.token, self.curator, cat.code)
            if done.verdict == "verified":
                _say(("verified ", "bold green"), f"{item.token} as {cat.code}: the first label agrees (committed)")
            else:
                _say(("disputed ", "bold yellow"), f"{item.token}: you chose {cat.code}, the first label was "
                     f"{done.label} (committed)")
        else:
            self.queue.submit(item.token, self.curator, cat.code)
            _say(("labelled ", "bold green"), f"{item.token} as {cat.code} (committed)")
        self.answered += 1

    def _skip(self, item) -> bool:
        reason = self._read_line("reason for skipping (one line, empty to cancel): ")
        if not reason or not reason.strip():
            _say("skip cancelled: a skip needs a reason")
            return False
        self.queue.skip(item.token, self.curator, reason.strip())
        _say(("skipped ", "bold"), f"{item.token} ({reason.strip()}); you will not be offered it again (committed)")
        return True

    def _new_category(self, item) -> bool:
        text = self._read_line("NHTSA search (describe the scenario, empty to cancel): ")
        if not text or not text.strip():
            _say("new category cancelled")
            return False
        try:
            matches = search_nhtsa(text, top=5)
        except ValueError as exc:
            _say(("refused: ", "bold red"), one_line(exc))
            return False
        for i, m in enumerate(matches, 1):
            _say("  ", (str(i), "bold cyan"), f"  NHTSA {m.number:>2}  {m.name}", (f"  ({m.group}, {m.share_percent:.1f} "
                                                                                 "% of crashes)", "dim"))
        choice = self._read_line(f"which (1-{len(matches)}, empty to cancel): ")
        if not choice or not choice.strip():
            _say("new category cancelled")
            return False
        if not choice.strip().isdigit() or not 1 <= int(choice) <= len(matches):
            _say(("refused: ", "bold red"), f"{choice.strip()!r}: give a number 1-{len(matches)}; nothing changed")
            return False
        match = matches[int(choice) - 1]
        code = self._read_line("code for it (2-8 capitals or digits, e.g. LTAP; empty to cancel): ")
        if not code or not code.strip():
            _say("new category cancelled")
            return False
        try:
            cat = category_from_nhtsa(match.number, code.strip())
            self.queue.add_category(cat, self.curator)
        except ValueError as exc:  # QueueError is one
            _say(("refused: ", "bold red"), one_line(exc), "; nothing changed")
            return False
        _say(("added category ", "bold"), f"{cat.code} ({cat.name}, NHTSA {match.number}) to {self.queue.path} "
             "(committed)")
        self._choose(item, cat)
        return True

    def _open_picture(self, item) -> None:
        picture = self._picture(item)
        if picture.path is None:
            _say(("no picture to open: ", "yellow"), picture.error or "?")
            return
        reason = no_display_reason()
        if reason is not None:
            _say(f"{reason}: nothing opened; the picture is {picture.path}")
        elif open_in_viewer(picture.path):
            _say(f"opened {picture.path} in the system viewer")
        else:
            _say(f"the system viewer could not start: nothing opened; the picture is {picture.path}")


# --------------------------------------------------------------------------------------- command
@domain_errors
def label_command(
    db: Path = typer.Option(..., "--db", help="The label queue (SQLite file)."),
    curator: str = typer.Option(..., "--curator", help="Your name, as the queue records it."),
    data_root: Path | None = DataRootOption,
    verify: bool = typer.Option(False, "--verify", help="Give second opinions on items others labelled."),
    open_viewer: bool = typer.Option(False, "--open", help="Open each picture in the system viewer too."),
    lease_s: float = typer.Option(600, "--lease-s", help="How long a claimed item stays yours without an answer."),
    pictures: Path | None = typer.Option(None, "--pictures", help="Folder for the pictures; default: DB's folder/pictures."),
) -> None:
    """Label queued frames with one key each, or give second opinions with --verify.

    Each screen shows one frame of the queue: its clip and token, the planner's PDMS and subscores, the clip's PDMS, the difficulty, and a picture (BEV beside the front camera, the human trajectory in green and the planner's in red), shown inline on iTerm2 / WezTerm / kitty / Ghostty, else as a path. Pictures need the data root (--data-root or $OPENSCENE_DATA_ROOT); without one the screen says there is none. The next frame's picture is drawn while you look.

    Keys: 1-9 and 0 choose the first ten categories, the letters other than s u n p q the rest, none included. s skips (asks a reason), u takes back your last label or verdict and shows that frame again, n makes a new category from the NHTSA pre-crash typology (search, pick, code) and labels the frame with it, p opens the picture, q quits. Every answer is committed at once; whatever way the session ends, the frames you hold are given back to the queue.

    With --verify the first curator's label is not shown (it would anchor yours): your category confirms the label (verified) or disputes it (disputed, both kept).

    On a terminal keys need no Enter; piped in, one key per line.
    """
    queue = LabelQueue.open(db)
    prefetcher = None
    try:
        root = data_root if data_root is not None else os.environ.get("OPENSCENE_DATA_ROOT")
        reason = "no data root (pass --data-root or set OPENSCENE_DATA_ROOT)"
        if root:
            prefetcher = _prefetcher(queue, Path(root), pictures if pictures is not None else db.parent / "pictures")
        keys = KeyReader()
        session = LabelSession(queue, curator, verify, lease_s, keys, prefetcher, reason, open_viewer)
        try:
            with keys:
                session.run()
        except KeyboardInterrupt:
            _say("interrupted")
            raise typer.Exit(130) from None
    finally:
        if prefetcher is not None:
            prefetcher.close()
        queue.close()


def _prefetcher(queue: LabelQueue, root: Path, out_dir: Path) -> Prefetcher:
    """A prefetcher whose loader (built in its worker) reads only the logs of the queue's items."""
    from navsafe.data.root import synthetic_label

    split = queue.split
    log_names = tuple(sorted({it.log_name for it in queue.items()}))
    try:
        note = synthetic_label(root)
    except (OSError, ValueError):
        note = "SYNTHETIC DATA? (unreadable SYNTHETIC.json)"

    def make_loader():
        from navsafe.data.loader import SceneLoader
        from navsafe.data.scene_filter import SceneFilter

        return SceneLoader(root, split, SceneFilter(frame_interval=1, has_route=False, log_names=log_names))

    return Prefetcher(make_loader, out_dir, note)
