"""The experiments' results store: one SQLite row per mission, written as it finishes.

An experiment of hundreds of missions runs for hours, on one machine or a cluster
(:mod:`sitl.missions.engine`); what it has measured must survive a killed run, and a re-run
must fly only what is missing. Each finished mission is one row, committed in its own
transaction (SQLite in WAL mode: a crash mid-write leaves the last committed row, never half
of one), so a killed run loses at most the missions in flight. A mission that kept failing
is a row too, with status ``failed``, its tries and its error, so it is never silently
missing from a summary; a re-run tries it again.

A mission is named by its :class:`Key`: the experiment (``coverage`` or ``search``), the
method (a search method or a coverage pattern), the seed, the footprint, the camera rate
and the fault (the keys ``search.csv`` has always resumed by), the inputs it was flown
with (a digest of the scenario and vehicle files, so that a run on another scenario in
the same folder is not taken for this one's) and the commit of the code that flew it
(``git describe``; ``unknown`` outside a git checkout). Rows of several commits may lie
side by side: a re-run skips a mission done at any commit unless asked for this commit's.

The store is versioned (``PRAGMA user_version``): a file of another version is refused
rather than read as this one.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import subprocess
import time
from collections.abc import Iterable
from functools import cache
from pathlib import Path
from typing import NamedTuple

__all__ = ["STORE_VERSION", "STORE_NAME", "Key", "Record", "ResultStore", "code_commit",
           "inputs_digest"]

#: The layout of the ``missions`` table; bump it when a column changes meaning.
STORE_VERSION = 1
#: The store's file name in an experiment's ``--out`` folder.
STORE_NAME = "results.sqlite"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS missions (
    experiment TEXT NOT NULL,
    method TEXT NOT NULL,
    seed INTEGER NOT NULL,
    footprint TEXT NOT NULL,
    camera_rate_hz REAL NOT NULL,
    fault TEXT NOT NULL,
    inputs TEXT NOT NULL,
    commit_id TEXT NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('done', 'failed')),
    tries INTEGER NOT NULL,
    error TEXT,
    row TEXT,
    finished_at REAL NOT NULL,
    PRIMARY KEY (experiment, method, seed, footprint, camera_rate_hz, fault, inputs, commit_id)
)
"""


class Key(NamedTuple):
    """What makes two missions the same one, the commit of the code aside."""

    experiment: str
    method: str
    seed: int
    footprint: str
    camera_rate_hz: float
    fault: str
    inputs: str


class Record(NamedTuple):
    """One stored mission: its result ``row`` (None when it failed) and how it went."""

    key: Key
    commit: str
    status: str
    tries: int
    error: str | None
    row: dict | None
    finished_at: float


@cache
def code_commit(where: str | None = None) -> str:
    """``git describe --always --dirty`` of the checkout holding this package (or
    ``where``), ``unknown`` outside one: the code that flew a mission, recorded with its row.

    Cached per process: a worker asks once, not once per mission.
    """
    root = Path(where) if where else Path(__file__).resolve().parents[2]
    try:
        p = subprocess.run(["git", "-C", str(root), "describe", "--always", "--dirty"],
                           capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return p.stdout.strip() if p.returncode == 0 and p.stdout.strip() else "unknown"


def inputs_digest(*paths: str | None) -> str:
    """A short digest of the input files a mission reads (``None``: the built-in one), so a
    store tells missions flown on other files apart; ``default`` when all are built in."""
    if all(p is None for p in paths):
        return "default"
    h = hashlib.sha256()
    for p in paths:
        h.update(b"\0" if p is None else Path(p).read_bytes())
        h.update(b"\1")
    return "sha256:" + h.hexdigest()[:16]


class ResultStore:
    """The SQLite results store at ``path`` (created with its folder if absent).

    Only the process that drives an experiment writes it (the workers return their rows),
    so one writer is the rule; WAL mode lets a reader (a summary, a plot) look meanwhile.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(self.path, timeout=30.0)
        try:
            version = self._db.execute("PRAGMA user_version").fetchone()[0]
            tables = {r[0] for r in self._db.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table'")}
        except sqlite3.DatabaseError as e:
            self._db.close()
            raise ValueError(f"{self.path}: not a results store ({e})") from e
        if tables and version != STORE_VERSION:
            self._db.close()
            raise ValueError(f"{self.path}: results store version {version}, this version "
                             f"reads {STORE_VERSION}; choose another --out")
        self._db.execute("PRAGMA journal_mode = WAL")
        # FULL: a committed row is on disk before the next mission's result is taken.
        self._db.execute("PRAGMA synchronous = FULL")
        with self._db:
            self._db.execute(_SCHEMA)
            self._db.execute(f"PRAGMA user_version = {STORE_VERSION}")

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def put(self, key: Key, commit: str, row: dict | None, *, status: str = "done",
            tries: int = 1, error: str | None = None) -> None:
        """Write one mission's outcome in its own transaction.

        A done row replaces a failed one of the same key at any commit (a re-run that
        succeeded); a failed row never replaces a done one of the same commit.
        """
        if status not in ("done", "failed"):
            raise ValueError(f"status must be done or failed, got {status!r}")
        if (status == "done") != (row is not None):
            raise ValueError("a done mission has a row, a failed one none")
        text = None if row is None else json.dumps(row)
        with self._db:
            if status == "failed" and self._db.execute(
                    "SELECT 1 FROM missions WHERE status = 'done' AND commit_id = ? AND "
                    + _WHERE, (commit, *key)).fetchone():
                return
            if status == "done":
                self._db.execute(
                    "DELETE FROM missions WHERE status = 'failed' AND " + _WHERE, tuple(key))
            self._db.execute(
                "INSERT OR REPLACE INTO missions VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (*key, commit, status, tries, error, text, time.time()))

    def records(self, experiment: str | None = None, commit: str | None = None
                ) -> list[Record]:
        """Every record (of ``experiment``, flown at ``commit``: None for any), in the order
        they were written."""
        q, args = "SELECT * FROM missions WHERE 1", []
        if experiment is not None:
            q, args = q + " AND experiment = ?", [*args, experiment]
        if commit is not None:
            q, args = q + " AND commit_id = ?", [*args, commit]
        out = []
        for r in self._db.execute(q + " ORDER BY finished_at, rowid", args):
            key = Key(r[0], r[1], int(r[2]), r[3], float(r[4]), r[5], r[6])
            out.append(Record(key, r[7], r[8], int(r[9]), r[10],
                              None if r[11] is None else json.loads(r[11]), float(r[12])))
        return out

    def latest(self, experiment: str, commit: str | None = None) -> dict[Key, Record]:
        """Per key, its done record if it has one (the latest, over commits), else its
        latest failed one."""
        out: dict[Key, Record] = {}
        for r in self.records(experiment, commit):
            old = out.get(r.key)
            if old is None or r.status == "done" or old.status == "failed":
                out[r.key] = r
        return out

    def done_keys(self, experiment: str, commit: str | None = None) -> set[Key]:
        """Keys with a done record (at ``commit``, or any): the missions a re-run skips."""
        return {k for k, r in self.latest(experiment, commit).items() if r.status == "done"}

    def import_rows(self, experiment: str, keyed: Iterable[tuple[Key, dict]],
                    commit: str) -> int:
        """Add rows measured before the store (a ``search.csv``), one transaction; keys
        already stored are left as they are. Returns how many were added."""
        n = 0
        with self._db:
            for key, row in keyed:
                if key.experiment != experiment or self._db.execute(
                        "SELECT 1 FROM missions WHERE " + _WHERE, tuple(key)).fetchone():
                    continue
                self._db.execute(
                    "INSERT INTO missions VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (*key, commit, "done", 1, None, json.dumps(row), time.time()))
                n += 1
        return n


_WHERE = ("experiment = ? AND method = ? AND seed = ? AND footprint = ? AND camera_rate_hz = ? "
          "AND fault = ? AND inputs = ?")
