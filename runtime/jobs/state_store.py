"""Crash-safe runtime state: the last completed cell and heading, and how far the plan got.

Written atomically after every move (temporary file, fsync, rename), with the previous good copy
kept beside it as ``<file>.prev``. A restarted runtime (after SIGTERM, SIGINT, SIGKILL or a power
cut) reads it back, so it knows where the robot is and does not re-drive finished moves of the
plan it was driving. A corrupt file is moved aside as ``<file>.corrupt`` with a one-line log
message, and the previous copy is used instead::

    {"version": 1, "cell": [2, 3], "heading": 2, "plan_id": "9f1c...", "revision": 2,
     "done": 5, "moves": 9, "created_at": "2026-12-13T01:00:00.000Z", "finished": false}
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from gridcourier.errors import ConfigError, PlanError
from gridcourier.fileio import atomic_write_text
from gridcourier.grid import Cell
from gridcourier.protocol import check_robot_id
from gridcourier.untrusted import load_json

log = logging.getLogger(__name__)

STATE_VERSION = 1
MAX_STATE_BYTES = 64_000


@dataclass(frozen=True, kw_only=True)
class SavedState:
    """What survives a restart."""

    cell: Cell
    """The last cell the robot completed a move on."""
    heading: int
    """Its heading then (0 LEFT, 1 UP, 2 RIGHT, 3 DOWN)."""
    plan_id: str | None = None
    """The plan being driven (or last driven)."""
    revision: int | None = None
    done: int = 0
    """Directions of that plan completed."""
    moves: int = 0
    """Directions in that plan."""
    created_at: str | None = None
    """The plan's ``created_at``, for rejecting replays of older plans."""
    finished: bool = True
    """Whether the plan was driven to its end (or dropped by a stop)."""
    robot_id: str | None = None
    """The robot id the runtime had when it wrote this: a different one at start means the robot
    was renamed, and its old retained topics are cleared."""

    def to_json(self) -> str:
        """As the file's JSON."""
        data = asdict(self)
        data["cell"] = list(self.cell)
        return json.dumps({"version": STATE_VERSION, **data}, separators=(",", ":"))

    @classmethod
    def from_json(cls, text: str | bytes) -> SavedState:
        """Read the file's JSON (bounded); ValueError (ConfigError is one) naming the problem."""
        data = load_json(text, "state", max_bytes=MAX_STATE_BYTES, max_depth=2, error=ConfigError)
        if not isinstance(data, dict) or data.get("version") != STATE_VERSION:
            raise ValueError("not a version 1 runtime state")
        cell = data.get("cell")
        if (not isinstance(cell, list) or len(cell) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in cell)):
            raise ValueError(f"cell must be a [row, col] pair, got {cell!r}")
        heading = data.get("heading")
        if heading not in (0, 1, 2, 3) or isinstance(heading, bool):
            raise ValueError(f"heading must be 0-3, got {heading!r}")
        fields: dict[str, Any] = {"cell": (cell[0], cell[1]), "heading": heading}
        for name, kind in (("plan_id", str), ("revision", int), ("done", int), ("moves", int),
                           ("created_at", str), ("finished", bool), ("robot_id", str)):
            value = data.get(name)
            if value is not None:
                if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
                    raise ValueError(f"{name} has the wrong type: {value!r}")
                fields[name] = value
        if "robot_id" in fields:
            try:
                check_robot_id(fields["robot_id"])
            except PlanError as exc:
                raise ValueError(f"robot_id: {exc}") from None
        return cls(**fields)


class StateStore:
    """Reads and writes the state file."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.prev = self.path.with_name(self.path.name + ".prev")
        self.problem: str | None = None
        """What was wrong with the file at load, for the status and the log."""

    def _read(self, path: Path) -> SavedState | None:
        if not path.exists():
            return None
        size = path.stat().st_size
        if size > MAX_STATE_BYTES:
            raise ValueError(f"{size} bytes; the most is {MAX_STATE_BYTES}")
        return SavedState.from_json(path.read_bytes())

    def check_path(self) -> None:
        """ConfigError unless the state file can be a file: a directory there is a wrong setting,
        never something to move aside as corrupt."""
        for path in (self.path, self.prev):
            if path.is_dir():
                raise ConfigError(f"state file {str(path)!r} is a directory; name a file in it instead")
        if self.path.parent.exists() and not self.path.parent.is_dir():
            raise ConfigError(f"the folder of state file {str(self.path)!r} is not a folder")

    def load(self) -> SavedState | None:
        """The saved state, None when there is none; a corrupt file falls back to the previous copy."""
        self.check_path()
        try:
            state = self._read(self.path)
            if state is not None or not self.prev.exists():
                return state
            # the state file was removed (by hand, or by a run of an older version): use the copy
        except (ValueError, UnicodeDecodeError, OSError) as exc:
            self.problem = f"state file {str(self.path)!r} is corrupt ({exc}); using the previous copy"
            log.error("%s", self.problem)
            with contextlib.suppress(OSError):
                os.replace(self.path, self.path.with_name(self.path.name + ".corrupt"))
        try:
            return self._read(self.prev)
        except (ValueError, UnicodeDecodeError, OSError) as exc:
            self.problem = f"state files {str(self.path)!r} and .prev are both unreadable ({exc})"
            log.error("%s", self.problem)
            return None

    def save(self, state: SavedState) -> None:
        """Write ``state`` atomically, keeping the current file as the previous copy."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists():
            # A second name for the current file, renamed over .prev: the state file itself is
            # never missing, so a reader (or a crash) always finds the old state or the new one.
            link = self.prev.with_name(self.prev.name + ".link")
            with contextlib.suppress(FileNotFoundError):
                os.unlink(link)
            try:
                os.link(self.path, link)
            except OSError:  # a filesystem without hard links: a copy does the same, a little slower
                shutil.copyfile(self.path, link)
            os.replace(link, self.prev)
        atomic_write_text(self.path, state.to_json(), private=True)
