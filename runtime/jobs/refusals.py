"""What the robot refused, remembered: a refused plan or job is never taken later.

A plan or job stays retained on the broker after the robot refused it (the robot may not clear
another sender's topic). Without this memory it came again at the next reconnect or restart and,
the reason gone (the robot idle now, at the start now), was taken and driven. Only refusals for
what the robot was doing then are kept (a bad signature or route is refused again anyway). Keys
are what makes a document itself: ``plan:<digest>`` of its id, revision, ``created_at`` and
signature, and ``job:<digest>`` of its id, ``created_at`` and signature (a plan without an id has
one made from its content). Beside the state file, written atomically on the writer thread::

    state.json.refused   {"version": 1, "refused": [["job:7c2e...", "job starts at [0, 0] but ..."], ...]}

Without a state file it is kept in memory for the run (and retained work is refused outright:
:meth:`runtime.service.RobotService.on_mqtt`).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

from gridcourier.errors import ConfigError
from gridcourier.fileio import atomic_write_text
from gridcourier.jobs import Job
from gridcourier.protocol import Plan
from gridcourier.untrusted import load_json, read_bounded

log = logging.getLogger(__name__)

VERSION = 1

#: Refusals remembered, newest kept.
MAX_REFUSALS = 500

#: Longest reason kept, in characters.
MAX_REASON = 300

#: The file's bound: every refusal at its longest reason, each character escaped (``\uXXXX``).
MAX_FILE_BYTES = MAX_REFUSALS * (MAX_REASON * 6 + 100)


class Refusals:
    """Keys of refused documents and why; saved through ``save`` (the service's writer)."""

    def __init__(self, path: Path | None, save: Callable[[Callable[[], None]], None] | None = None) -> None:
        """``path``: the file (None: memory only); ``save(write)`` runs ``write`` off the loop."""
        self.path = path
        self._save = save
        self._refused: OrderedDict[str, str] = OrderedDict()
        if path is not None and path.exists():
            try:
                self._refused = _read(path)
            except (OSError, ValueError) as exc:
                log.error("cannot read %s (%s): moved aside, the robot starts remembering anew", path, exc)
                with contextlib.suppress(OSError):
                    path.replace(path.with_name(path.name + ".corrupt"))

    def reason(self, key: str) -> str | None:
        """Why ``key`` was refused, None if it never was."""
        return self._refused.get(key)

    def add(self, key: str, reason: str) -> None:
        """Remember that ``key`` was refused, and why."""
        self._refused[key] = reason[:MAX_REASON]
        self._refused.move_to_end(key)
        while len(self._refused) > MAX_REFUSALS:
            self._refused.popitem(last=False)
        if self.path is not None and self._save is not None:
            text = json.dumps({"version": VERSION, "refused": [list(item) for item in self._refused.items()]})
            path = self.path
            self._save(lambda: atomic_write_text(path, text, private=True))


def _read(path: Path) -> OrderedDict[str, str]:
    data = load_json(read_bounded(path, "refusals", MAX_FILE_BYTES, ConfigError), "refusals",
                     max_bytes=MAX_FILE_BYTES, max_depth=3, error=ConfigError)
    if (not isinstance(data, dict) or data.get("version") != VERSION
            or not isinstance(data.get("refused"), list)):
        raise ValueError("not a version 1 refusals file")
    out: OrderedDict[str, str] = OrderedDict()
    for item in data["refused"][-MAX_REFUSALS:]:
        if (not isinstance(item, list) or len(item) != 2 or not all(isinstance(v, str) for v in item)
                or not 0 < len(item[0]) <= 300):
            raise ValueError(f"a refusal must be [key, reason], got {item!r:.60}")
        out[item[0]] = item[1][:MAX_REASON]
    return out


def plan_key(plan: Plan) -> str:
    """What makes ``plan`` itself: its id and revision, when it was made, and its signature (a
    MAC of all of it, when it is signed)."""
    return _key("plan", f"{plan.plan_id}#{plan.revision}", plan.created_at, plan.signature)


def job_key(job: Job) -> str:
    """What makes ``job`` itself, as :func:`plan_key`."""
    return _key("job", job.job_id, job.created_at, job.signature)


def _key(kind: str, name: str, created_at: str | None, signature: str | None) -> str:
    # a digest, not the text: ids from outside may hold anything (a lone surrogate, megabytes)
    text = json.dumps([name, created_at, signature])  # ASCII: every odd character escaped
    return f"{kind}:{hashlib.sha256(text.encode('ascii')).hexdigest()[:32]}"
