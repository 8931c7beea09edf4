"""Commands into the robot: acted on at once, answered, and the guard on the link they come by.

A base class of :class:`runtime.service.RobotService`, as :class:`runtime.link.plan_intake.PlanIntake`
is: it owns what a command does and how it is answered::

    MQTT cmd (its own connection) --> on_command: parse; a retained one is refused
        --> obey: the job's (confirm, cancel) or the robot's (stop, estop, resume)
        --> command_accepted / command_rejected, with the command's id
    the commands' connection down for command_link_timeout_s --> stopped, plans refused until back
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any

from gridcourier.errors import PlanError
from gridcourier.grid import Cell, Direction
from gridcourier.protocol import Command, Plan
from gridcourier.runtime.config import RuntimeConfig
from gridcourier.runtime.hardware.hardware import Clock, sleep_or_wake
from gridcourier.runtime.jobs.jobs import JobRunner
from gridcourier.runtime.link.releases import Releases
from gridcourier.runtime.link.vda5050 import VdaVehicle
from gridcourier.runtime.motion.control import DriveController
from gridcourier.runtime.motion.odometry import Pose

log = logging.getLogger(__name__)


class CommandDesk:
    """Taking commands: what each does to the robot, its answer, and the link guard."""

    config: RuntimeConfig
    clock: Clock
    controller: DriveController
    jobs: JobRunner
    releases: Releases
    vda: VdaVehicle | None
    state: str
    cell: Cell
    heading: Direction
    fault: str | None
    fault_from_state: str | None
    link_problem: str | None
    _link_down_since: float | None
    _link_changed: asyncio.Event
    _pending: Plan | None
    _stop_requested: bool
    _wake: asyncio.Event

    def _event(self, event: str, **fields: Any) -> None:
        raise NotImplementedError

    def stop_now(self, reason: str) -> None:
        raise NotImplementedError

    def _relocate(self, cmd: Command) -> str | None:
        raise NotImplementedError

    def on_command(self, payload: bytes, retained: bool = False) -> None:
        """A command's bytes: parsed, acted on, and answered (``command_accepted``/``_rejected``)."""
        try:
            cmd = Command.from_json(payload)
        except PlanError as exc:
            self._event("command_rejected", reason=str(exc))
            return
        if retained:
            log.warning("a retained %s command was ignored", cmd.command)
            self._answer(cmd, f"{cmd.command}: a retained command is never acted on (it would be acted "
                              "on again at every reconnect); clear it and send it unretained")
            return
        self.obey(cmd)

    def _answer(self, cmd: Command, refusal: str | None, **more: Any) -> None:
        """Tell the sender of ``cmd`` whether it was taken (``refusal`` None) or why not."""
        fields: dict[str, Any] = {"command": cmd.command, "command_id": cmd.id, **more}
        if cmd.job_id is not None:
            fields["job_id"] = cmd.job_id
        if refusal is None:
            self._event("command_accepted", **fields)
        else:
            self._event("command_rejected", reason=refusal, **fields)

    def command_link(self, up: bool) -> None:
        """The commands' connection (the link) came up or went down."""
        if up:
            self._link_down_since = None
            if self.link_problem is not None:
                log.info("the command link is back: plans are taken again (a stopped robot waits for resume)")
                self.link_problem = None
                self.jobs.wake()
                self.releases.resume()  # moves released while it was down (an idle robot only)
                if self.vda is not None:
                    self.vda.drive_on()
        elif self._link_down_since is None:
            self._link_down_since = self.clock.now()
        self._link_changed.set()

    async def _link_guard(self) -> None:
        """Stop the robot once its commands' connection has been down ``command_link_timeout_s``."""
        timeout = self.config.command_link_timeout_s
        if self._link_down_since is not None:  # counted from when the robot can move, not from its building
            self._link_down_since = self.clock.now()
        while True:
            self._link_changed.clear()
            since = self._link_down_since
            if since is None or self.link_problem is not None or not timeout:
                await self._link_changed.wait()
                continue
            if self.clock.now() < since + timeout:
                await sleep_or_wake(self.clock, since + timeout, self._link_changed)
                continue
            self.link_problem = (f"the command link has been down for more than {timeout:g} s: no e-stop "
                                 "could reach this robot")
            log.error("%s", self.link_problem)
            if self.state == "driving" or self._pending is not None:
                self._halt_now()
                self.state = "stopped"
                self._event("stopped", reason=self.link_problem)

    def _halt_now(self) -> None:
        """Drop the plan and stop the motors (not latched: the next plan or resume may go)."""
        self._stop_requested = True
        self._pending = None
        self.controller.emergency_stop()
        self.controller.resume()

    def _latch_estop(self, reason: str) -> None:
        """The e-stop is latched (the controller has zeroed the motors): drop what was to come."""
        log.warning("e-stop: %s", reason)
        self._pending = None
        self.releases.forget()
        self.state = "estop"
        self._event("stopped", reason=reason)

    def command(self, name: str) -> None:
        """Carry out command ``name`` and answer it, as if it came from the broker."""
        self.obey(Command(command=name))

    def obey(self, cmd: Command) -> None:
        """Carry out ``cmd``: the job's (``confirm``, ``cancel``) or the robot's; then answer it."""
        if cmd.command == "confirm" and self.releases.epoch is not None:  # a stop of a fleet task
            refusal = self.releases.confirm()
            where = {} if refusal else {"plan_id": self.releases.epoch, "move": self.releases.confirmed_at}
            self._answer(cmd, refusal, **where)
        elif cmd.command in ("confirm", "cancel"):
            self._answer(cmd, self.jobs.command(cmd))
        elif cmd.command == "relocate":
            self._answer(cmd, self._relocate(cmd))
        else:
            self._answer(cmd, self._robot_command(cmd.command))

    def _robot_command(self, name: str) -> str | None:
        """``estop``: motors off now, latched; ``stop``: halt after dropping the plan; ``resume``
        (refused while the hardware e-stop button reads pressed). None when done, else why not."""
        log.info("command %s", name)
        if name == "resume" and self.controller.hw.estop_pressed():
            return "the e-stop button is pressed: release it, then resume"
        if name == "estop":
            self.controller.emergency_stop()
            self._latch_estop("estop")
        elif name == "stop":
            self.stop_now("stop")
            if self.vda is not None:
                self.vda.operator_stopped()
        elif name == "resume":
            self.controller.resume()
            self._stop_requested = False
            if self.fault_from_state is not None:  # the operator has placed the robot at the start
                log.info("resume: the robot is taken to be at %s", list(self.cell))
                self.fault_from_state, self.fault = None, None
                self.state = "idle"
            if self.controller.lost is not None:
                # the operator has put the robot back on its last cell (a stop since changes nothing)
                self.controller.relocate(Pose.at(self.cell, self.heading))
                log.info("resume: relocated at %s facing %s", list(self.cell), self.heading.name)
                self.fault = None
                self.state = "idle"
            if self.state in ("estop", "stopped"):
                self.state = "idle"
            self._wake.set()
            self.jobs.wake()  # a job paused by the stop or e-stop goes on
            self.releases.resume()  # so do released fleet moves after a stop (an e-stop forgot them)
            if self.vda is not None:
                self.vda.resume()  # and a VDA 5050 order's base (the vehicle keeps its order)
        return None

