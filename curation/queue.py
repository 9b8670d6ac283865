"""The label queue: one SQLite file (WAL) shared by every curator of a curation round.

Items are frames (tokens), queued from the weakest clips first. An item's life::

    pending --claim--> claimed --submit--> labelled --claim_verification--> checking --verify--> verified | disputed
       ^                 |  (lease expired or skip)                            | (lease expired)
       +-----------------+                                     labelled <------+

* A claim is a lease (``lease_s``, default 10 min): a curator who crashes or walks away does not
  hold items forever; expired leases are returned at the next claim or status call by anyone.
* ``skip`` returns the item to the queue with a reason; the same curator is not offered it again.
* ``undo`` takes back the curator's own last label while it is not verified: the item is claimed by
  them again, with a fresh lease.
* A second curator confirms or disputes a label (``verify``); a disputing curator gives their own
  category. Cohen's kappa between first and second labels: :func:`agreement`.
* Every change writes a row to ``audit`` (who, when, action, old and new state and label) in the
  same transaction as the change itself: one ``BEGIN IMMEDIATE`` transaction per operation, so an
  operation is either committed whole or not at all, whatever kills the process, and two
  curators never claim the same item (the claim's select and update run under the write lock).

Categories are navsafe's ten (:mod:`navsafe.categories`, copied in when the queue is made), ``none``,
and the queue's own (``add_category``: they extend the same table,
:meth:`navsafe.categories.CategoryTable.extend`), stored in the database. ``meta`` holds the schema version, the split the queue
was built for and its data label (synthetic or real). Schema changes are numbered migrations
(``MIGRATIONS``); opening an older file applies the missing ones, a newer one is refused.
"""

from __future__ import annotations

import contextlib
import json
import os
import sqlite3
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from curation.categories import NONE_CATEGORY, NONE_CODE, Category, builtin_categories, validate_code
from navsafe.categories import CategoryTable, navsafe_categories
from navsafe.errors import NavsafeError
from navsafe.process_group import cmdline
from navsafe.safe_text import check_name, check_text

APP_ID = "navsafe-curation-queue"
SCHEMA_VERSION = 2
DEFAULT_LEASE_S = 600.0

PENDING, CLAIMED, LABELLED, CHECKING, VERIFIED, DISPUTED = ("pending", "claimed", "labelled", "checking", "verified",
                                                            "disputed")
STATES = (PENDING, CLAIMED, LABELLED, CHECKING, VERIFIED, DISPUTED)

#: Schema migrations: version -> statements that bring version - 1 to it.
MIGRATIONS: dict[int, tuple[str, ...]] = {
    1: (
        "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
        "CREATE TABLE categories (code TEXT PRIMARY KEY, name TEXT NOT NULL, definition TEXT NOT NULL, "
        "nhtsa TEXT NOT NULL, source TEXT NOT NULL, added_by TEXT, added_at REAL, position INTEGER NOT NULL)",
        "CREATE TABLE items (token TEXT PRIMARY KEY, log_name TEXT NOT NULL, rank INTEGER NOT NULL, "
        "state TEXT NOT NULL, curator TEXT, lease_expires REAL, label TEXT, labeller TEXT, labelled_at REAL, "
        "verifier TEXT, verdict TEXT, verify_label TEXT, verified_at REAL, info TEXT NOT NULL, queued_at REAL NOT NULL)",
        "CREATE INDEX items_state ON items (state, rank)",
        "CREATE TABLE skips (token TEXT NOT NULL, curator TEXT NOT NULL, reason TEXT NOT NULL, at REAL NOT NULL)",
        "CREATE TABLE audit (id INTEGER PRIMARY KEY AUTOINCREMENT, at REAL NOT NULL, token TEXT, curator TEXT, "
        "action TEXT NOT NULL, old_state TEXT, new_state TEXT, old_label TEXT, new_label TEXT, detail TEXT)",
    ),
    # 2: a priority that orders the queue before the rank (repopulation queues similar frames first)
    2: ("ALTER TABLE items ADD COLUMN priority REAL NOT NULL DEFAULT 0",
        "DROP INDEX items_state",
        "CREATE INDEX items_state ON items (state, priority DESC, rank)"),
}


class QueueError(NavsafeError):
    """A refused queue operation (one line: what, which token or file, why)."""


@dataclass(frozen=True)
class Item:
    """One queued frame."""

    token: str
    log_name: str
    rank: int
    state: str
    curator: str | None
    lease_expires: float | None
    label: str | None
    labeller: str | None
    verifier: str | None
    verdict: str | None
    verify_label: str | None
    info: dict[str, Any]
    priority: float


_ITEM_COLUMNS = ("token, log_name, rank, state, curator, lease_expires, label, labeller, verifier, verdict, "
                 "verify_label, info, priority")


def _item(row: Sequence[Any]) -> Item:
    return Item(*row[:11], json.loads(row[11]), float(row[12]))


class LabelQueue:
    """A label queue database (see the module). Open with :meth:`create` or :meth:`open`."""

    def __init__(self, path: Path, conn: sqlite3.Connection, clock=time.time, read_only: str | None = None) -> None:
        self.path = path
        self._conn = conn
        self._clock = clock
        #: why the queue is open read-only (None: open for writing)
        self.read_only = read_only

    # ---------------------------------------------------------------- opening
    @classmethod
    def create(cls, path: str | Path, split: str, data_label: str, target: int | None = None,
               clock=time.time) -> LabelQueue:
        """A new, empty queue at ``path`` (refused if the file exists) for frames of ``split``."""
        path = Path(path)
        if path.exists():
            raise QueueError(f"{path}: exists already; open it, or choose another --db")
        path.parent.mkdir(parents=True, exist_ok=True)
        conn = _connect(path)
        queue = cls(path, conn, clock)
        with queue._write():
            for version in sorted(MIGRATIONS):
                for stmt in MIGRATIONS[version]:
                    conn.execute(stmt)
            now = clock()
            conn.executemany("INSERT INTO meta VALUES (?, ?)", [
                ("app", APP_ID), ("schema_version", str(SCHEMA_VERSION)), ("split", split),
                ("data_label", data_label), ("created_at", repr(now)), ("target", str(target or 0))])
            for pos, cat in enumerate((*builtin_categories(), NONE_CATEGORY)):
                conn.execute("INSERT INTO categories VALUES (?, ?, ?, ?, ?, NULL, NULL, ?)",
                             (cat.code, cat.name, cat.definition, json.dumps(list(cat.nhtsa)), cat.source, pos))
            queue._audit(None, None, "create", detail=json.dumps({"split": split, "data_label": data_label}))
        return queue

    @classmethod
    def open(cls, path: str | Path, clock=time.time, read_only: bool = False) -> LabelQueue:
        """An existing queue; a missing, corrupt or foreign file is refused in one line, unchanged.

        ``read_only`` (the commands that only read: status, agreement, export, category list)
        opens it read-only, so it can be read on a read-only file system or from a file without
        write permission; a queue that cannot be written is opened read-only whatever was asked,
        and a command that then writes is refused saying so (:meth:`_write`)."""
        path = Path(path)
        if not path.is_file():
            raise QueueError(f"{path}: no such label queue (make one with `navsafe curate queue --db {path} --from ...`)")
        with open(path, "rb") as f:
            head = f.read(16)
        if head != b"SQLite format 3\x00":
            raise QueueError(f"{path}: not a label queue (not an SQLite database)")
        # identify the file read-only first: nothing (not even the journal mode) changes in a file
        # that turns out not to be a queue
        unwritable = read_only_reason(path)
        probe = _connect_read_only(path, unwritable is not None)
        try:
            tables = {r[0] for r in probe.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            app = probe.execute("SELECT value FROM meta WHERE key = 'app'").fetchone() if "meta" in tables else None
        except sqlite3.OperationalError as exc:
            probe.close()
            if "locked" in str(exc) or "busy" in str(exc):
                raise QueueError(_busy_message(path)) from None
            raise QueueError(f"{path}: cannot be read ({exc})") from None
        except sqlite3.DatabaseError as exc:
            probe.close()
            raise QueueError(f"{path}: not a label queue (corrupt SQLite file: {exc})") from None
        if app is None or app[0] != APP_ID:
            probe.close()
            raise QueueError(f"{path}: not a label queue (an SQLite database of something else)")
        if read_only or unwritable is not None:
            queue = cls(path, probe, clock, read_only=unwritable or "opened read-only")
            version = int(queue.meta("schema_version"))
            if version != SCHEMA_VERSION:
                probe.close()
                raise QueueError(f"{path}: schema version {version}, this navsafe reads {SCHEMA_VERSION}"
                                 + ("; upgrade navsafe" if version > SCHEMA_VERSION else
                                    f" (a command that writes it migrates it{'' if unwritable is None else ', but it is ' + unwritable})"))
            return queue
        probe.close()
        conn = _connect(path)
        queue = cls(path, conn, clock)
        queue._migrate()
        return queue

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> LabelQueue:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _migrate(self) -> None:
        version = int(self.meta("schema_version"))
        if version > SCHEMA_VERSION:
            self.close()
            raise QueueError(f"{self.path}: schema version {version} is newer than this navsafe's "
                             f"{SCHEMA_VERSION}; upgrade navsafe")
        if version == SCHEMA_VERSION:
            return
        with self._write():
            for v in range(version + 1, SCHEMA_VERSION + 1):
                for stmt in MIGRATIONS[v]:
                    self._conn.execute(stmt)
            self._conn.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(SCHEMA_VERSION),))
            self._audit(None, None, "migrate", detail=f"{version} -> {SCHEMA_VERSION}")

    @contextlib.contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        """One write transaction, taken before reading (BEGIN IMMEDIATE), committed or rolled back whole."""
        if self.read_only is not None:
            raise QueueError(f"{self.path}: read-only ({self.read_only}); this command changes the queue")
        conn = self._conn
        try:
            conn.execute("BEGIN IMMEDIATE")
        except sqlite3.OperationalError as exc:
            if "readonly" in str(exc) or "read-only" in str(exc):
                raise QueueError(f"{self.path}: read-only ({exc}); this command changes the queue") from None
            if "locked" in str(exc) or "busy" in str(exc):
                raise QueueError(_busy_message(self.path)) from None
            raise
        try:
            yield conn
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        conn.execute("COMMIT")

    def _audit(self, token: str | None, curator: str | None, action: str, old_state: str | None = None,
               new_state: str | None = None, old_label: str | None = None, new_label: str | None = None,
               detail: str | None = None) -> None:
        self._conn.execute("INSERT INTO audit (at, token, curator, action, old_state, new_state, old_label, new_label, "
                           "detail) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                           (self._clock(), token, curator, action, old_state, new_state, old_label, new_label, detail))

    # ---------------------------------------------------------------- metadata and categories
    def meta(self, key: str) -> str:
        row = self._conn.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        if row is None:
            raise QueueError(f"{self.path}: no '{key}' in its meta table")
        return row[0]

    @property
    def split(self) -> str:
        return self.meta("split")

    def categories(self) -> list[Category]:
        """Every category the queue offers: the shipped ten, then the queue's own, then ``none``."""
        rows = self._conn.execute("SELECT code, name, definition, nhtsa, source FROM categories "
                                  "ORDER BY code = 'none', position").fetchall()
        return [Category(r[0], r[1], r[2], tuple(json.loads(r[3])), r[4]) for r in rows]

    def table(self) -> CategoryTable:
        """The queue's categories but ``none`` as one table: navsafe's (as the queue was made with
        them), then the queue's own, in order."""
        return CategoryTable(navsafe_categories().version, tuple(c for c in self.categories() if c.code != NONE_CODE))

    def category(self, code: str) -> Category:
        for cat in self.categories():
            if cat.code == code:
                return cat
        known = ", ".join(c.code for c in self.categories())
        raise QueueError(f"unknown category {code!r}; this queue has {known} (add one with "
                         "`navsafe curate category add`)")

    def add_category(self, category: Category, curator: str) -> None:
        """Add a category: the queue's table extended by it; refused if its code is not a valid new
        code (ValueError) or its code or name is taken (QueueError)."""
        validate_code(category.code)
        _check_curator(curator)
        check_name(category.name, "category name", 80)
        check_text(category.definition, "category definition", 1000)
        with self._write() as conn:
            taken = conn.execute("SELECT 1 FROM categories WHERE code = ? OR lower(name) = lower(?)",
                                 (category.code, category.name)).fetchone()
            if taken:
                raise QueueError(f"category {category.code} ({category.name}): code or name already in {self.path}")
            self.table().extend(category)  # the same rules as navsafe's own table
            pos = conn.execute("SELECT COALESCE(MAX(position), 0) + 1 FROM categories").fetchone()[0]
            conn.execute("INSERT INTO categories VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                         (category.code, category.name, category.definition, json.dumps(list(category.nhtsa)),
                          category.source, curator, self._clock(), pos))
            self._audit(None, curator, "add_category", new_label=category.code,
                        detail=json.dumps({"name": category.name, "nhtsa": list(category.nhtsa)}))

    # ---------------------------------------------------------------- filling
    def enqueue(self, rows: Iterable[dict[str, Any]], split: str, priority: float = 0.0) -> int:
        """Queue frames (dicts with ``token``, ``log_name``, ``rank`` and any extra info, e.g. the
        planner's PDMS and subscores); tokens already queued are left as they are. Returns how many
        were added. Refused whole if ``split`` is not the queue's."""
        if split != self.split:
            raise QueueError(f"{self.path} queues frames of split '{self.split}'; these come from split '{split}'")
        rows = list(rows)
        now = self._clock()
        with self._write() as conn:
            before = conn.total_changes
            for r in rows:
                info = {k: v for k, v in r.items() if k not in ("token", "log_name", "rank")}
                conn.execute("INSERT OR IGNORE INTO items (token, log_name, rank, state, info, queued_at, priority) "
                             "VALUES (?, ?, ?, ?, ?, ?, ?)",
                             (str(r["token"]), str(r["log_name"]), int(r["rank"]), PENDING,
                              json.dumps(info, default=float), now, priority))
            added = conn.total_changes - before
            self._audit(None, None, "enqueue", detail=json.dumps({"offered": len(rows), "added": added}))
        return added

    def prioritise(self, tokens: Sequence[str], priority: float, curator: str | None = None) -> int:
        """Move pending ``tokens`` to the front (higher ``priority`` first). Returns how many moved."""
        with self._write() as conn:
            n = 0
            for t in tokens:
                n += conn.execute("UPDATE items SET priority = ? WHERE token = ? AND state = ?",
                                  (priority, t, PENDING)).rowcount
            self._audit(None, curator, "prioritise", detail=json.dumps({"tokens": len(tokens), "moved": n,
                                                                         "priority": priority}))
        return n

    # ---------------------------------------------------------------- claiming and labelling
    def _release_expired(self, conn: sqlite3.Connection) -> None:
        now = self._clock()
        for state, back in ((CLAIMED, PENDING), (CHECKING, LABELLED)):
            rows = conn.execute("SELECT token, curator FROM items WHERE state = ? AND lease_expires < ?",
                                (state, now)).fetchall()
            for token, curator in rows:
                conn.execute("UPDATE items SET state = ?, lease_expires = NULL, "
                             "curator = CASE WHEN ? = 'pending' THEN NULL ELSE curator END, "
                             "verifier = CASE WHEN ? = 'labelled' THEN NULL ELSE verifier END WHERE token = ?",
                             (back, back, back, token))
                self._audit(token, curator, "lease_expired", state, back)

    def claim(self, curator: str, n: int = 1, lease_s: float = DEFAULT_LEASE_S) -> list[Item]:
        """Up to ``n`` pending items for ``curator`` (front of the queue first; not those they skipped),
        each with a lease of ``lease_s`` seconds. Items they already hold are returned first."""
        return self._claim(curator, n, lease_s, PENDING, CLAIMED, "curator", "claim")

    def item(self, token: str) -> Item:
        row = self._conn.execute(f"SELECT {_ITEM_COLUMNS} FROM items WHERE token = ?", (token,)).fetchone()
        if row is None:
            raise QueueError(f"token {token}: not in the queue {self.path}")
        return _item(row)

    def submit(self, token: str, curator: str, category: str, note: str | None = None) -> Item:
        """Label ``token`` with ``category`` (a code). Allowed for the item's claimant (also after the
        lease ran out, unless someone else claimed it since) and for a pending item; committed when
        this returns."""
        _check_curator(curator)
        cat = self.category(category)
        with self._write() as conn:
            it = self._locked_item(conn, token)
            if it.state == CLAIMED and it.curator != curator and (it.lease_expires or 0) >= self._clock():
                raise QueueError(f"token {token}: claimed by {it.curator} until "
                                 f"{time.strftime('%H:%M:%S', time.localtime(it.lease_expires))}; not yours to label")
            if it.state not in (PENDING, CLAIMED):
                raise QueueError(f"token {token}: already {it.state} ({it.label} by {it.labeller}); "
                                 "the labeller can `undo` it while it is not verified")
            conn.execute("UPDATE items SET state = ?, curator = NULL, lease_expires = NULL, label = ?, labeller = ?, "
                         "labelled_at = ? WHERE token = ?", (LABELLED, cat.code, curator, self._clock(), token))
            self._audit(token, curator, "label", it.state, LABELLED, it.label, cat.code, detail=note)
        return self.item(token)

    def skip(self, token: str, curator: str, reason: str) -> None:
        """Give a claimed item back with a reason; ``curator`` is not offered it again."""
        _check_curator(curator)
        if not reason.strip():
            raise QueueError(f"skip {token}: give a reason")
        with self._write() as conn:
            it = self._locked_item(conn, token)
            if it.state not in (CLAIMED, CHECKING) or (it.curator != curator and it.verifier != curator):
                raise QueueError(f"token {token}: not claimed by {curator} (state {it.state})")
            back = PENDING if it.state == CLAIMED else LABELLED
            conn.execute("UPDATE items SET state = ?, lease_expires = NULL, "
                         "curator = CASE WHEN ? = 'pending' THEN NULL ELSE curator END, "
                         "verifier = CASE WHEN ? = 'labelled' THEN NULL ELSE verifier END WHERE token = ?",
                         (back, back, back, token))
            conn.execute("INSERT INTO skips VALUES (?, ?, ?, ?)", (token, curator, reason, self._clock()))
            self._audit(token, curator, "skip", it.state, back, detail=reason)

    def release(self, token: str, curator: str) -> None:
        """Give a claimed item back without a reason (e.g. a curator quits with items in hand)."""
        with self._write() as conn:
            it = self._locked_item(conn, token)
            if it.state == CLAIMED and it.curator == curator:
                conn.execute("UPDATE items SET state = ?, curator = NULL, lease_expires = NULL WHERE token = ?",
                             (PENDING, token))
                self._audit(token, curator, "release", CLAIMED, PENDING)
            elif it.state == CHECKING and it.verifier == curator:
                conn.execute("UPDATE items SET state = ?, verifier = NULL, lease_expires = NULL WHERE token = ?",
                             (LABELLED, token))
                self._audit(token, curator, "release", CHECKING, LABELLED)

    def undo(self, curator: str) -> Item:
        """Take back ``curator``'s last label (or verdict) that is still undoable: the item is theirs
        again (claimed, fresh lease). Refused when there is none."""
        _check_curator(curator)
        with self._write() as conn:
            rows = conn.execute("SELECT token, action, old_state, old_label FROM audit WHERE curator = ? AND action IN "
                                "('label', 'verify', 'undo') ORDER BY id DESC", (curator,)).fetchall()
            undone: dict[str, int] = {}  # per token: undos not yet matched to an older label/verdict
            target = None
            for token, action, old_state, old_label in rows:
                if action == "undo":
                    undone[token] = undone.get(token, 0) + 1
                elif undone.get(token, 0):
                    undone[token] -= 1
                else:
                    target = (token, action, old_state, old_label)
                    break
            if target is None:
                raise QueueError(f"undo: {curator} has no label or verdict to take back")
            token, action, _, _ = target
            it = self._locked_item(conn, token)
            lease = self._clock() + DEFAULT_LEASE_S
            if action == "label":
                if it.state != LABELLED or it.labeller != curator:
                    raise QueueError(f"undo: token {token} is {it.state} now (verified or checked by "
                                     f"{it.verifier}); it can no longer be taken back")
                conn.execute("UPDATE items SET state = ?, curator = ?, lease_expires = ?, label = NULL, labeller = NULL, "
                             "labelled_at = NULL WHERE token = ?", (CLAIMED, curator, lease, token))
                self._audit(token, curator, "undo", LABELLED, CLAIMED, it.label, None)
            else:
                if it.state not in (VERIFIED, DISPUTED) or it.verifier != curator:
                    raise QueueError(f"undo: token {token} is {it.state} now; the verdict can no longer be taken back")
                conn.execute("UPDATE items SET state = ?, lease_expires = ?, verdict = NULL, verify_label = NULL, "
                             "verified_at = NULL WHERE token = ?", (CHECKING, lease, token))
                self._audit(token, curator, "undo", it.state, CHECKING, it.verify_label, None)
        return self.item(token)

    # ---------------------------------------------------------------- verification
    def claim_verification(self, curator: str, n: int = 1, lease_s: float = DEFAULT_LEASE_S) -> list[Item]:
        """Up to ``n`` labelled items that ``curator`` did not label, for a second opinion."""
        return self._claim(curator, n, lease_s, LABELLED, CHECKING, "verifier", "claim_verification")

    def _claim(self, curator: str, n: int, lease_s: float, source: str, target: str, holder: str,
               action: str) -> list[Item]:
        """Claim up to ``n`` items in state ``source`` for ``curator`` (moved to ``target``, the
        curator in column ``holder``, with a lease): those they already hold first, then the front of
        the queue, never an item they skipped nor (verification) one they labelled themselves."""
        _check_curator(curator)
        if n < 1:
            raise QueueError(f"{action}: n must be >= 1, got {n}")
        own_labels = " AND labeller != ?" if target == CHECKING else ""
        with self._write() as conn:
            self._release_expired(conn)
            now = self._clock()
            held = conn.execute(f"SELECT {_ITEM_COLUMNS} FROM items WHERE state = ? AND {holder} = ? "
                                "ORDER BY priority DESC, rank LIMIT ?", (target, curator, n)).fetchall()
            fresh = conn.execute(
                f"SELECT {_ITEM_COLUMNS} FROM items WHERE state = ?{own_labels} AND token NOT IN "
                "(SELECT token FROM skips WHERE curator = ?) ORDER BY priority DESC, rank LIMIT ?",
                (source, *([curator] if own_labels else []), curator, n - len(held))).fetchall() if len(held) < n else []
            for row in held + fresh:
                conn.execute(f"UPDATE items SET state = ?, {holder} = ?, lease_expires = ? WHERE token = ?",
                             (target, curator, now + lease_s, row[0]))
            for row in fresh:
                self._audit(row[0], curator, action, source, target)
        return [self.item(row[0]) for row in held + fresh]

    def verify(self, token: str, curator: str, category: str, note: str | None = None) -> Item:
        """The second curator's category for a labelled item: the same as the first label confirms
        it (``verified``), another disputes it (``disputed``, both kept)."""
        _check_curator(curator)
        cat = self.category(category)
        with self._write() as conn:
            it = self._locked_item(conn, token)
            if it.labeller == curator:
                raise QueueError(f"token {token}: {curator} labelled it; a second curator must verify it")
            if it.state == CHECKING and it.verifier not in (None, curator) and (it.lease_expires or 0) >= self._clock():
                raise QueueError(f"token {token}: being checked by {it.verifier}")
            if it.state not in (LABELLED, CHECKING):
                raise QueueError(f"token {token}: is {it.state}, not labelled and awaiting verification")
            verdict = VERIFIED if cat.code == it.label else DISPUTED
            conn.execute("UPDATE items SET state = ?, verifier = ?, verdict = ?, verify_label = ?, verified_at = ?, "
                         "lease_expires = NULL WHERE token = ?", (verdict, curator, verdict, cat.code, self._clock(), token))
            self._audit(token, curator, "verify", it.state, verdict, it.label, cat.code, detail=note)
        return self.item(token)

    def _locked_item(self, conn: sqlite3.Connection, token: str) -> Item:
        row = conn.execute(f"SELECT {_ITEM_COLUMNS} FROM items WHERE token = ?", (token,)).fetchone()
        if row is None:
            raise QueueError(f"token {token}: not in the queue {self.path}")
        return _item(row)

    # ---------------------------------------------------------------- reading
    def items(self, states: Sequence[str] | None = None) -> list[Item]:
        q = f"SELECT {_ITEM_COLUMNS} FROM items"
        args: tuple = ()
        if states:
            q += f" WHERE state IN ({', '.join('?' * len(states))})"
            args = tuple(states)
        return [_item(r) for r in self._conn.execute(q + " ORDER BY priority DESC, rank", args)]

    def labelled(self) -> dict[str, str]:
        """``token -> category code`` of every labelled item (the second curator's label where disputed
        is not taken: disputed items keep their first label; see :meth:`items` for both)."""
        return {r[0]: r[1] for r in self._conn.execute("SELECT token, label FROM items WHERE label IS NOT NULL")}

    def audit(self) -> list[dict[str, Any]]:
        cols = ("id", "at", "token", "curator", "action", "old_state", "new_state", "old_label", "new_label", "detail")
        return [dict(zip(cols, r)) for r in self._conn.execute(f"SELECT {', '.join(cols)} FROM audit ORDER BY id")]

    def status(self) -> dict[str, Any]:
        """Counts per state, per curator (labels, verdicts, held), per category; progress to the target."""
        if self.read_only is None:
            with self._write() as conn:  # expired leases are returned before counting
                self._release_expired(conn)
        c = self._conn
        states = dict.fromkeys(STATES, 0)
        states.update(dict(c.execute("SELECT state, COUNT(*) FROM items GROUP BY state").fetchall()))
        curators: dict[str, dict[str, int]] = {}
        for who, n in c.execute("SELECT labeller, COUNT(*) FROM items WHERE labeller IS NOT NULL GROUP BY labeller"):
            curators.setdefault(who, {"labels": 0, "verdicts": 0, "held": 0, "skips": 0})["labels"] = n
        for who, n in c.execute("SELECT verifier, COUNT(*) FROM items WHERE verdict IS NOT NULL GROUP BY verifier"):
            curators.setdefault(who, {"labels": 0, "verdicts": 0, "held": 0, "skips": 0})["verdicts"] = n
        for who, n in c.execute("SELECT COALESCE(verifier, curator), COUNT(*) FROM items WHERE state IN (?, ?) "
                                "GROUP BY 1", (CLAIMED, CHECKING)):
            curators.setdefault(who, {"labels": 0, "verdicts": 0, "held": 0, "skips": 0})["held"] = n
        for who, n in c.execute("SELECT curator, COUNT(*) FROM skips GROUP BY curator"):
            curators.setdefault(who, {"labels": 0, "verdicts": 0, "held": 0, "skips": 0})["skips"] = n
        per_cat = dict.fromkeys((cat.code for cat in self.categories()), 0)
        per_cat.update(dict(c.execute("SELECT label, COUNT(*) FROM items WHERE label IS NOT NULL GROUP BY label")))
        target = int(self.meta("target")) or sum(states.values())
        safety = sum(n for code, n in per_cat.items() if code != NONE_CODE)
        done = states[LABELLED] + states[CHECKING] + states[VERIFIED] + states[DISPUTED]
        return {"db": str(self.path), "split": self.split, "data_label": self.meta("data_label"),
                "items": sum(states.values()), "states": states, "curators": curators, "categories": per_cat,
                "labelled": done, "safety_critical": safety, "target": target,
                "progress": done / target if target else 0.0}


def _check_curator(curator: str) -> None:
    """A curator name: printable (no line break, tab or terminal escape), 1-64 characters."""
    if not isinstance(curator, str) or not curator.strip() or len(curator) > 64:
        raise QueueError(f"curator name {curator!r}: give a name of 1-64 characters")
    check_name(curator, "curator name", 64)


#: how long a command waits for another curator's write to finish (s); $NAVSAFE_QUEUE_WAIT_S
DEFAULT_WAIT_S = 30.0


def wait_s() -> float:
    """The bounded wait for the write lock: $NAVSAFE_QUEUE_WAIT_S, else :data:`DEFAULT_WAIT_S`."""
    raw = os.environ.get("NAVSAFE_QUEUE_WAIT_S", "").strip()
    if not raw:
        return DEFAULT_WAIT_S
    try:
        value = float(raw)
    except ValueError:
        raise QueueError(f"$NAVSAFE_QUEUE_WAIT_S={raw[:20]!r}: expected seconds (a number)") from None
    if not 0 <= value <= 3600:
        raise QueueError(f"$NAVSAFE_QUEUE_WAIT_S={value:g}: expected 0-3600 s")
    return value


def read_only_reason(path: Path) -> str | None:
    """Why ``path`` cannot be written (a read-only file system, no write permission on the file or
    its folder, where SQLite keeps its -wal and -shm files), or None."""
    try:
        if os.statvfs(path).f_flag & os.ST_RDONLY:
            return "a read-only file system"
    except (OSError, AttributeError):
        pass
    if not os.access(path, os.W_OK):
        return "no write permission on the file"
    if not os.access(path.parent, os.W_OK | os.X_OK):
        return f"no write permission on its folder {path.parent}"
    return None


def holders(path: Path) -> list[str]:
    """Other processes that have the queue (or its -wal file) open, as ``pid N (command line)``:
    read from /proc where there is one (Linux); empty elsewhere or when none can be seen."""
    proc = Path("/proc")
    if not proc.is_dir():
        return []
    names = {os.fspath(path.resolve()), os.fspath(path.resolve()) + "-wal"}
    out = []
    for pid_dir in proc.iterdir():
        if not pid_dir.name.isdigit() or int(pid_dir.name) == os.getpid():
            continue
        try:
            if any(os.readlink(fd) in names for fd in (pid_dir / "fd").iterdir()):
                cmd = cmdline(int(pid_dir.name)) or ""
                out.append(f"pid {pid_dir.name} ({''.join(ch for ch in cmd if ch.isprintable())[:100] or '?'})")
        except OSError:
            continue
    return sorted(out)


def _busy_message(path: Path) -> str:
    who = holders(path)
    held = f"open by {'; '.join(who[:3])}" if who else "held by another connection"
    return (f"{path}: busy: another command is writing the queue ({held}); waited {wait_s():g} s "
            "(raise the wait with $NAVSAFE_QUEUE_WAIT_S, or try again when it is done)")


def _connect_read_only(path: Path, unwritable: bool) -> sqlite3.Connection:
    """A read-only connection. Where the queue's folder cannot be written, SQLite cannot make the
    WAL's -shm file that a reader needs: the file is then opened as immutable (nobody can change
    it there either)."""
    uri = path.resolve().as_uri()
    conn = sqlite3.connect(f"{uri}?mode=ro", uri=True, timeout=wait_s(), isolation_level=None,
                           check_same_thread=False)
    if not unwritable:
        return conn
    try:
        conn.execute("SELECT 1 FROM sqlite_master LIMIT 1").fetchall()
        return conn
    except sqlite3.OperationalError:
        conn.close()
        return sqlite3.connect(f"{uri}?immutable=1", uri=True, isolation_level=None, check_same_thread=False)


def _connect(path: Path) -> sqlite3.Connection:
    """A connection in autocommit mode (transactions are explicit), WAL, waiting a bounded time
    (:func:`wait_s`) for the lock."""
    conn = sqlite3.connect(os.fspath(path), timeout=wait_s(), isolation_level=None, check_same_thread=False)
    try:
        conn.execute(f"PRAGMA busy_timeout = {int(wait_s() * 1000)}")
        conn.execute("PRAGMA journal_mode = WAL")
        # NORMAL in WAL mode: a committed transaction survives the process being killed (it is in the
        # WAL file); only a power loss could drop the last ones, which FULL would also fsync against
        conn.execute("PRAGMA synchronous = NORMAL")
        conn.execute("PRAGMA foreign_keys = ON")
    except sqlite3.OperationalError as exc:
        conn.close()
        if "locked" in str(exc) or "busy" in str(exc):
            raise QueueError(_busy_message(path)) from None
        if "readonly" in str(exc):
            raise QueueError(f"{path}: read-only ({exc})") from None
        raise QueueError(f"{path}: cannot be opened ({exc})") from None
    except sqlite3.DatabaseError as exc:
        conn.close()
        raise QueueError(f"{path}: not a label queue (corrupt SQLite file: {exc})") from None
    return conn


def agreement(queue: LabelQueue) -> dict[str, Any]:
    """Cohen's kappa between first and second labels over the verified and disputed items: overall
    (all categories as one nominal scale) and per category (that category vs any other)."""
    from sklearn.metrics import cohen_kappa_score

    pairs = [(it.label, it.verify_label) for it in queue.items([VERIFIED, DISPUTED])]
    out: dict[str, Any] = {"pairs": len(pairs), "agreeing": sum(a == b for a, b in pairs)}
    if not pairs:
        return {**out, "kappa": float("nan"), "per_category": {}}
    first, second = [p[0] for p in pairs], [p[1] for p in pairs]
    out["kappa"] = _kappa(cohen_kappa_score, first, second)
    per: dict[str, dict[str, float]] = {}
    for code in sorted(set(first) | set(second)):
        a = [x == code for x in first]
        b = [x == code for x in second]
        per[code] = {"n_first": int(sum(a)), "n_second": int(sum(b)), "both": int(sum(x and y for x, y in zip(a, b))),
                     "kappa": _kappa(cohen_kappa_score, a, b)}
    out["per_category"] = per
    return out


def _kappa(fn, a: Sequence[Any], b: Sequence[Any]) -> float:
    """Cohen's kappa; 1.0 when both raters agree on every item with a single value (sklearn's 0/0)."""
    if list(a) == list(b):
        return 1.0
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return float(fn(a, b))
