"""Releases from a fleet coordinator: the moves this robot may drive, and no more.

A robot in a fleet takes no timed plan: a coordinator releases moves as the cells ahead clear
(:mod:`gridcourier.protocol.fleet`). The robot drives what is released, in order, reports each
move (``move_start``, ``move_done``) and holds at the last released cell until more comes. A robot
that never hears of a fleet works exactly as before::

    release (QoS 1) --> checked: for this robot, its epoch, signed if plans must be, every cell a
                        free cell of the robot's own course, each a step from the last
                    --> the moves not yet known are added; the robot drives them as one plan from
                        its next cell boundary (a plan under way is extended there)

A release may end at a stop that waits for a person (``"wait": "confirm"``): the robot holds
there whatever else is released, reports ``arrived_at`` with ``"waiting": "confirm"``, and goes
on after a ``confirm`` command, whose answer names the epoch and the move count (the coordinator
plans it on when it hears that).

The robot's own knowledge wins: a release that leaves its course, jumps a cell, or comes retained
(it would come again at every reconnect) is refused, and nothing moves.
"""

from __future__ import annotations

import logging
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any

from gridcourier.errors import PlanError
from gridcourier.fields import check_fits
from gridcourier.grid import Cell, cells_to_directions
from gridcourier.protocol import Plan, Release, future_problem, parse_time, utc_now_iso
from gridcourier.signing import verify

if TYPE_CHECKING:
    from gridcourier.runtime.service import RobotService

log = logging.getLogger(__name__)


class Releases:
    """This robot's time in a fleet: its epoch, the moves done and the cells released beyond them."""

    def __init__(self, host: RobotService) -> None:
        self.host = host
        self.epoch: str | None = None
        self.done = 0
        """fleet moves driven (numbered from 0 when the robot joined, the epoch)"""
        self.cells: list[Cell] = []
        """cells of the released moves ``done``, ``done + 1``, ... not yet driven"""
        self.refused = 0
        self.revision = 0
        self.created_at: str | None = None
        """the newest release's time: the plan it is driven as carries it (a replay is older)"""
        self.hold: int | None = None
        """the move count at which the robot waits for a confirm (a stop of a fleet task)"""
        self.confirmed_at: int | None = None
        """the move count last confirmed at (a release repeating that wait is not waited for again)"""

    @property
    def driving(self) -> bool:
        """Whether the robot is driving released moves now."""
        plan = self.host.plan
        return self.host.state == "driving" and plan is not None and plan.plan_id == self.epoch

    def on_payload(self, payload: bytes, retained: bool) -> None:
        """Take a release message; a bad one is refused in a log line and an event, never raised."""
        release = None
        try:
            if retained:
                raise PlanError("a retained release is not taken: it would come again at every reconnect")
            release = Release.from_json(payload)
            self._take(release)
        except PlanError as exc:
            self.refused += 1
            log.warning("release refused: %s", exc)
            # the epoch refused: a coordinator tells a refusal of its robot's epoch from a late one
            named = {"plan_id": release.epoch[:64]} if release is not None else {}
            self.host.report("plan_rejected", source="fleet", reason=str(exc)[:500], **named)

    def _take(self, release: Release) -> None:
        host = self.host
        if release.robot_id != host.robot_id:
            raise PlanError(f"release is for robot {release.robot_id!r:.40}, this is {host.robot_id!r}")
        if host._key is not None:
            verify(release, host._key)
        problem = future_problem(release.created_at, datetime.now(UTC), "release")
        if problem is not None:
            raise PlanError(problem)
        created, newest = parse_time(release.created_at), host.latest_created
        if (created is not None and newest is not None and created < newest and release.epoch == self.epoch
                and release.end <= self.done + len(self.cells)):
            # a late repeat of moves this robot knows (a coordinator that lost its lease had sent
            # it as another took over): nothing in it to take, and nothing to refuse
            log.info("release of moves %d-%d again, late: nothing new", release.first, release.end - 1)
            return
        if created is not None and newest is not None and created < newest:
            # a release older than what this robot drove last: replayed, or from a coordinator
            # that is not the fleet's now (the state file keeps the newest across restarts)
            raise PlanError(f"release was made at {release.created_at:.40}, before the newest plan or "
                            "release taken (replayed or stale)")
        if host.state in ("estop", "fault", "lost"):
            raise PlanError(f"the robot is in {host.state}: a release waits for resume and a new epoch")
        if release.epoch != self.epoch:
            if release.first != 0 or self.driving:
                raise PlanError(f"release of epoch {release.epoch:.20} starts at move {release.first}; "
                                "a new epoch starts at 0, with the robot at rest")
            self.epoch, self.done, self.cells = release.epoch, 0, []
            log.info("fleet epoch %s from %s", release.epoch, list(host.cell))
        known = self.done + len(self.cells)
        fresh = list(release.cells[known - release.first:]) if release.end > known else []
        if release.first > known:
            raise PlanError(f"release starts at move {release.first}, but this robot knows {known} moves")
        if fresh:  # every check before anything changes
            end = self.cells[-1] if self.cells else self._position()
            directions = cells_to_directions([end, *fresh])  # PlanError for a cell that is not a step on
            if host.course is not None:
                check_fits(host.course, end, directions)
        if release.wait == "confirm" and release.end == self.confirmed_at and self.done == release.end:
            # confirmed here already, yet the coordinator still holds the robot: it missed the
            # answer (down at the time); say it again (it takes a confirm of a stop once)
            self._confirmed()
        elif release.wait == "confirm" and release.end != self.confirmed_at and release.end >= self.done:
            self.hold = release.end
            if not fresh and self.waiting:
                self._announce(host.cell)
        if not fresh:
            return
        self.cells.extend(fresh)
        self.created_at = release.created_at
        self._drive()

    def _position(self) -> Cell:
        """Where the robot will be at its next cell boundary."""
        return self.host.next_cell if self.host.state == "driving" else self.host.cell

    def forget(self) -> None:
        """An e-stop, a fault or a lost position: the coordinator takes this robot for an obstacle
        and plans the others around it; it must drive nothing more of this epoch (it joins again,
        in a new one, once it reports itself idle)."""
        if self.epoch is not None:
            log.info("fleet epoch %s given up at %s", self.epoch, list(self.host.cell))
        self.epoch, self.done, self.cells = None, 0, []
        self.hold = self.confirmed_at = None

    @property
    def waiting(self) -> bool:
        """Whether the robot stands at a stop of its fleet task, waiting for a confirm."""
        return self.hold is not None and self.done == self.hold and not self.driving

    def _announce(self, cell: Cell) -> None:
        self.host.report("arrived_at", cell=cell, place=f"{cell[0]},{cell[1]}", waiting="confirm",
                         plan_id=self.epoch, move=self.done)

    def confirm(self) -> str | None:
        """A person confirmed the stop the robot waits at: drive on. None when taken, else why not."""
        if not self.waiting:
            return ("confirm: the robot is not waiting for a confirmation (a fleet robot waits only at "
                    "its task's stops)")
        self.confirmed_at, self.hold = self.hold, None
        self._drive()
        return None

    def _confirmed(self) -> None:
        self.host.report("command_accepted", command="confirm", plan_id=self.epoch, move=self.confirmed_at)

    def status_fields(self) -> dict[str, Any]:
        """The fleet's part of the robot's retained state: its epoch, the moves of it done, and
        what it waits for."""
        if self.epoch is None:
            return {}
        fields: dict[str, Any] = {"fleet_epoch": self.epoch, "fleet_done": self.done}
        if self.waiting:
            cell = self.host.cell
            fields |= {"waiting": "confirm", "place": f"{cell[0]},{cell[1]}"}
        return fields

    def resume(self) -> None:
        """After a stop is lifted: drive on through what was released (nothing was revoked)."""
        if self.cells:
            self._drive()

    def _drive(self) -> None:
        """Drive the released cells from the next cell boundary (extending the plan under way);
        a stopped robot keeps them for its resume."""
        host = self.host
        if host.state not in ("idle", "driving") or host.link_problem is not None:
            return  # a robot no e-stop could reach starts nothing; it drives on once the link is back
        start = self._position()
        ahead = self.done + (host.committed_in(self.cells) if self.driving else 0)
        rest = self.cells[ahead - self.done:None if self.hold is None else max(0, self.hold - self.done)]
        if not rest:
            return
        self.revision += 1
        plan = Plan(directions=tuple(cells_to_directions([start, *rest])), plan_id=self.epoch or "",
                    revision=self.revision, robot_id=host.robot_id, start=start,
                    created_at=self.created_at or utc_now_iso())
        host._take(plan, ahead)

    def moved(self, seq: int, cell: Cell) -> None:
        """Fleet move ``seq`` ended on ``cell``."""
        if seq == self.done and self.cells and self.cells[0] == cell:
            self.cells.pop(0)
            self.done += 1
            if self.done == self.hold:
                self._announce(cell)
