"""Messages that workers (training threads, network tasks) post to the console's UI."""

from __future__ import annotations

from textual.message import Message

from gridcourier.protocol import RobotReport
from gridcourier.rl.training import Progress, TrainResult


class FromOutside(Message):
    """What a worker, a thread or the broker tells the UI: it can land while the app is closing."""


class TrainProgress(FromOutside):
    """A learner's progress report, from its training thread."""

    def __init__(self, progress: Progress) -> None:
        super().__init__()
        self.progress = progress


class TrainDone(FromOutside):
    """A learner finished (converged, ran out of budget or was cancelled)."""

    def __init__(self, result: TrainResult, purpose: str, revision: int) -> None:
        super().__init__()
        self.result = result
        self.purpose = purpose
        """``train`` (the operator asked) or ``replan`` (the course changed under a driving robot)."""
        self.revision = revision
        """The course draft's revision when the run started: the result is stale after any edit."""


class TrainFailed(FromOutside):
    """A learner could not run (bad hyperparameters, torch missing, ...)."""

    def __init__(self, algo: str, reason: str) -> None:
        super().__init__()
        self.algo = algo
        self.reason = reason


class RobotMessage(FromOutside):
    """A message from a robot's telemetry, state, availability or event topic."""

    def __init__(self, robot_id: str, name: str, data: RobotReport) -> None:
        super().__init__()
        self.robot_id = robot_id
        self.name = name
        self.data = data
        """Typed: Telemetry, RobotState, RobotEvent, or ``online``/``offline``."""


class LinkChanged(FromOutside):
    """The broker connection came up or went down."""

    def __init__(self, connected: bool, detail: str) -> None:
        super().__init__()
        self.connected = connected
        self.detail = detail


class Published(FromOutside):
    """A publish to one target finished: ``ok`` with where it went, or not with why."""

    def __init__(self, target: str, ok: bool, detail: str) -> None:
        super().__init__()
        self.target = target
        self.ok = ok
        self.detail = detail
