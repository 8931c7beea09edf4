"""Crash-safe jobs: the queue, how far the current job got, and the jobs already done.

Beside the state file ``state.json``::

    state.json.jobs/progress.json   {"version": 1, "queue": ["7c2e...", ...], "stop": 1,
                                     "phase": "waiting", "leg_revision": 1, "leg_done": 0,
                                     "wait_until": 1765825200.5, "finished": ["1a2b...", ...]}
    state.json.jobs/<digest>.json   each queued job, exactly as it arrived (written once)

Every file is written atomically (temporary file, fsync, rename). Leg progress within a stop is the
state file's (the leg is a plan ``<job_id>/<stop>``); this file moves on at each stop. A file that
cannot be read is moved aside as ``.corrupt`` with one log line, and the robot starts without jobs.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

from gridcourier.errors import ConfigError, PlanError
from gridcourier.fileio import atomic_write_bytes, atomic_write_text
from gridcourier.jobs import Job
from gridcourier.protocol import MAX_PLAN_BYTES
from gridcourier.untrusted import load_json, read_bounded

log = logging.getLogger(__name__)

PROGRESS_VERSION = 1

#: Most finished job ids remembered (so a redelivered retained job is not done twice).
MAX_FINISHED = 200

PHASES = ("driving", "waiting")


@dataclass(kw_only=True)
class JobProgress:
    """Where the queue stands."""

    queue: list[str] = field(default_factory=list)
    """Job ids, the current job first."""
    stop: int = 0
    """The stop the current job drives to or waits at."""
    phase: str = "driving"
    """``driving`` to the stop, or ``waiting`` at it."""
    leg_revision: int = 1
    """Revision of the leg's plan: bumped each time the leg is taken up again after a stop."""
    leg_done: int = 0
    """Moves of the leg done before that revision's plan began."""
    wait_until: float | None = None
    """Wall-clock time (``time.time()``) a timed wait ends."""
    finished: list[str] = field(default_factory=list)
    """Ids of jobs done or cancelled, newest last."""

    def to_json(self) -> str:
        """As the file's JSON."""
        return json.dumps({"version": PROGRESS_VERSION, "queue": self.queue, "stop": self.stop,
                           "phase": self.phase, "leg_revision": self.leg_revision, "leg_done": self.leg_done,
                           "wait_until": self.wait_until, "finished": self.finished[-MAX_FINISHED:]})

    @classmethod
    def from_json(cls, raw: bytes) -> JobProgress:
        """Read the file (bounded); ValueError naming what is wrong."""
        data = load_json(raw, "job progress", max_bytes=200_000, max_depth=2, error=ConfigError)
        if not isinstance(data, dict) or data.get("version") != PROGRESS_VERSION:
            raise ValueError("not a version 1 job progress file")

        def ids(name: str) -> list[str]:
            value = data.get(name, [])
            if not isinstance(value, list) or not all(isinstance(v, str) and 0 < len(v) <= 200
                                                      for v in value):
                raise ValueError(f"{name} must be a list of job ids")
            return value

        def count(name: str, low: int) -> int:
            value = data.get(name, low)
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value < 2**31:
                raise ValueError(f"{name} must be a whole number of at least {low}, got {value!r:.40}")
            return value

        phase = data.get("phase", "driving")
        if phase not in PHASES:
            raise ValueError(f"phase must be driving or waiting, got {phase!r:.40}")
        wait_until = data.get("wait_until")
        if wait_until is not None and (isinstance(wait_until, bool)
                                       or not isinstance(wait_until, (int, float))
                                       or not math.isfinite(wait_until)):
            raise ValueError(f"wait_until must be a time, got {wait_until!r:.40}")
        return cls(queue=ids("queue"), stop=count("stop", 0), phase=phase,
                   leg_revision=count("leg_revision", 1), leg_done=count("leg_done", 0),
                   wait_until=float(wait_until) if wait_until is not None else None, finished=ids("finished"))


def _file_name(job_id: str) -> str:
    return hashlib.sha256(job_id.encode("utf-8", "surrogatepass")).hexdigest()[:32] + ".json"


class JobStore:
    """Reads and writes the jobs folder beside the state file."""

    def __init__(self, state_file: str | os.PathLike[str]) -> None:
        self.folder = Path(str(state_file) + ".jobs")
        self.progress_path = self.folder / "progress.json"
        self.problem: str | None = None
        """What was wrong at load, for the status and the log."""

    def load(self) -> tuple[JobProgress, dict[str, Job]]:
        """The progress and the queued jobs; empty (and a :attr:`problem`) when unreadable."""
        if self.folder.exists() and not self.folder.is_dir():
            raise ConfigError(f"jobs folder {str(self.folder)!r} is not a folder")
        if not self.progress_path.exists():
            return JobProgress(), {}
        try:
            progress = JobProgress.from_json(read_bounded(self.progress_path, "job progress", 200_000,
                                                          ConfigError))
            jobs = {}
            for job_id in progress.queue:
                raw = read_bounded(self.folder / _file_name(job_id), "job", MAX_PLAN_BYTES, ConfigError)
                job = Job.from_json(raw)
                if job.job_id != job_id:
                    raise ValueError(f"the file of job {job_id} holds job {job.job_id}")
                jobs[job_id] = job
            if progress.queue and progress.stop >= len(jobs[progress.queue[0]].stops):
                raise ValueError(f"stop {progress.stop} is past the end of job {progress.queue[0]}")
        except (ValueError, PlanError, UnicodeDecodeError, OSError) as exc:
            self.problem = (f"jobs file {str(self.progress_path)!r} is unreadable ({exc}); "
                            "starting without jobs")
            log.error("%s", self.problem)
            with contextlib.suppress(OSError):
                os.replace(self.progress_path, self.progress_path.with_name("progress.json.corrupt"))
            return JobProgress(), {}
        return progress, jobs

    def add(self, job_id: str, document: bytes) -> None:
        """Write a job's document as it arrived (before the progress that names it)."""
        self.folder.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(self.folder / _file_name(job_id), document, private=True)

    def save(self, progress_json: str, drop: list[str]) -> None:
        """Write the progress, then remove the files of jobs ``drop`` (done or cancelled)."""
        self.folder.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.progress_path, progress_json, private=True)
        for job_id in drop:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.folder / _file_name(job_id))


def job_document(job: Job) -> bytes:
    """A job's document, for a job that came decoded (the blob poller's) rather than as bytes."""
    return job.to_json().encode("utf-8")
