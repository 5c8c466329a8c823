"""The SQLite results store of a sweep: its configuration and one row per identification.

Each row is committed as it completes (WAL journal), so a killed sweep loses at most the rows in
flight and never corrupts the store; re-running the same sweep resumes from what is there.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path
from typing import Any, Iterator

from pilotsim.errors import PilotsimError

SCHEMA_VERSION = 1
_MAGIC = "pilotsim-results"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS results (
    condition TEXT NOT NULL,
    realization INTEGER NOT NULL,
    seed INTEGER NOT NULL,
    estimates TEXT NOT NULL,
    std_errors TEXT NOT NULL,
    std_errors_robust TEXT NOT NULL,
    cost REAL NOT NULL,
    vaf REAL NOT NULL,
    converged INTEGER NOT NULL,
    within_bounds INTEGER NOT NULL,
    n_evaluations INTEGER NOT NULL,
    seconds REAL NOT NULL,
    PRIMARY KEY (condition, realization)
);
"""

_COLUMNS = ("condition", "realization", "seed", "estimates", "std_errors", "std_errors_robust", "cost", "vaf",
            "converged", "within_bounds", "n_evaluations", "seconds")
_JSON = {"estimates", "std_errors", "std_errors_robust"}


class Store:
    """A results store on disk. Use ``Store.create`` for a new sweep and ``Store.open`` to read."""

    def __init__(self, path: Path, conn: sqlite3.Connection) -> None:
        self.path = path
        self.conn = conn

    # -- opening ------------------------------------------------------------------------------
    @staticmethod
    def _connect(path: Path) -> sqlite3.Connection:
        try:
            return sqlite3.connect(path, timeout=30)
        except sqlite3.DatabaseError as exc:
            raise PilotsimError(f"{path}: not a pilotsim results store ({exc})") from None

    def _for_writing(self) -> None:
        """WAL journal: a crash mid-write leaves the last committed state intact."""
        self.conn.execute("PRAGMA journal_mode=WAL")
        self.conn.execute("PRAGMA synchronous=NORMAL")

    @classmethod
    def open(cls, path: str | Path) -> "Store":
        """Open an existing store for reading; refuse anything that is not a pilotsim store."""
        p = Path(path)
        if not p.exists():
            raise PilotsimError(f"{p}: no such store")
        if p.is_dir():
            raise PilotsimError(f"{p}: is a folder, not a results store")
        with open(p, "rb") as fh:
            head = fh.read(16)
        if head and not head.startswith(b"SQLite format 3"):
            raise PilotsimError(f"{p}: not a pilotsim results store (not an SQLite file)")
        store = cls(p, cls._connect(p))
        if store._magic() != _MAGIC:
            store.close()
            raise PilotsimError(f"{p}: not a pilotsim results store")
        return store

    @classmethod
    def for_sweep(cls, path: str | Path, config: dict[str, Any], identity: dict[str, Any],
                  new: bool = False) -> "Store":
        """Open ``path`` to run the sweep ``config``: create it, or resume it if its identity matches."""
        p = Path(path)
        if p.exists() and new:
            for suffix in ("", "-wal", "-shm"):
                Path(str(p) + suffix).unlink(missing_ok=True)
        if p.exists():
            store = cls.open(p)
            theirs = store.meta("identity")
            if theirs != identity:
                diff = sorted(k for k in set(theirs or {}) | set(identity)
                              if (theirs or {}).get(k) != identity.get(k))
                store.close()
                raise PilotsimError(f"{p} holds a sweep with another configuration (differs in: "
                                    f"{', '.join(diff)}); use --new to replace it or --store for another file")
            store._for_writing()
            store.set_meta("config", config)
            return store
        if not p.parent.exists():
            raise PilotsimError(f"{p}: folder {p.parent} does not exist")
        conn = cls._connect(p)
        store = cls(p, conn)
        store._for_writing()
        with conn:
            conn.executescript(_SCHEMA)
        store.set_meta("magic", _MAGIC)
        store.set_meta("schema_version", SCHEMA_VERSION)
        store.set_meta("identity", identity)
        store.set_meta("config", config)
        return store

    def _magic(self) -> str | None:
        try:
            row = self.conn.execute("SELECT value FROM meta WHERE key='magic'").fetchone()
        except sqlite3.DatabaseError:
            return None
        return json.loads(row[0]) if row else None

    # -- metadata -----------------------------------------------------------------------------
    def set_meta(self, key: str, value: Any) -> None:
        with self.conn:
            self.conn.execute("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)", (key, json.dumps(value)))

    def meta(self, key: str) -> Any:
        row = self.conn.execute("SELECT value FROM meta WHERE key=?", (key,)).fetchone()
        return json.loads(row[0]) if row else None

    # -- rows ---------------------------------------------------------------------------------
    def done(self) -> set[tuple[str, int]]:
        return {(c, r) for c, r in self.conn.execute("SELECT condition, realization FROM results")}

    def add(self, row: dict[str, Any]) -> None:
        """Insert one identification and commit it."""
        values = [json.dumps(row[c]) if c in _JSON else row[c] for c in _COLUMNS]
        with self.conn:
            self.conn.execute(f"INSERT OR REPLACE INTO results ({', '.join(_COLUMNS)}) "
                              f"VALUES ({', '.join('?' * len(_COLUMNS))})", values)

    def rows(self, condition: str | None = None) -> Iterator[dict[str, Any]]:
        sql = f"SELECT {', '.join(_COLUMNS)} FROM results"
        args: tuple = ()
        if condition is not None:
            sql += " WHERE condition=?"
            args = (condition,)
        for values in self.conn.execute(sql + " ORDER BY condition, realization", args):
            row = dict(zip(_COLUMNS, values))
            for c in _JSON:
                row[c] = json.loads(row[c])
            row["converged"], row["within_bounds"] = bool(row["converged"]), bool(row["within_bounds"])
            yield row

    def count(self) -> int:
        return int(self.conn.execute("SELECT COUNT(*) FROM results").fetchone()[0])

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> "Store":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
