"""The operator's work, without a screen: training jobs, plans, signing, publishing, replanning.

:class:`~gridcourier.console.app.ConsoleApp` lays out widgets and binds keys; everything it does
with results, plans and the network goes through an :class:`Operator`, which tests drive
directly (no Textual). The rules it keeps:

- a result is current only for the course revision it was trained on (an edit makes it stale,
  and a stale result is never published);
- the first publish of a plan makes a new ``plan_id``; a replan publishes revision n+1 of it,
  starting at the robot's next cell;
- a plan goes to the broker (retained) and to the blob server (POST once, PUT after), each
  target's outcome reported on its own, and is signed first when a key file is set.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import AsyncIterator, Callable
from collections.abc import Set as AbstractSet
from dataclasses import dataclass, replace
from typing import Any

from gridcourier.console.links import PublishError, RobotWatcher, publish_blob, publish_mqtt
from gridcourier.console.robots import RobotView
from gridcourier.console.settings import ConsoleSettings
from gridcourier.errors import GridcourierError
from gridcourier.grid import Cell, Course, directions_to_cells
from gridcourier.protocol import Plan, course_reference, utc_now_iso
from gridcourier.rl.training import Cancel, Progress, TrainResult
from gridcourier.signing import load_key, sign

log = logging.getLogger(__name__)

#: Most progress reports a training job passes on per second (the rest are dropped, not queued).
PROGRESS_HZ = 20.0


class NotNow(GridcourierError, RuntimeError):
    """The operator asked for something that cannot be done yet; the message says why."""


@dataclass(frozen=True)
class Outcome:
    """How publishing to one target went: ``ok`` with where it went, or not with why."""

    target: str
    """``mqtt``, ``jsonblob`` or ``signing``."""
    ok: bool
    detail: str


def run_training(algo: str, course: Course, config: Any, cancel: Cancel,
                 report: Callable[[Progress], None], *, hz: float = PROGRESS_HZ,
                 clock: Callable[[], float] = time.perf_counter) -> TrainResult:
    """Train ``algo`` (``q`` or ``dqn``) on ``course``; ``report`` gets at most ``hz`` reports a second."""
    last = [-1.0 / hz]

    def throttled(p: Progress) -> None:
        now = clock()
        if now - last[0] >= 1.0 / hz:
            last[0] = now
            report(p)

    if algo == "q":
        from gridcourier.rl import qlearning

        result, _ = qlearning.train(course, config, on_progress=throttled, cancel=cancel)
    elif algo == "dqn":
        from gridcourier.rl import dqn

        result, _ = dqn.train(course, config, on_progress=throttled, cancel=cancel)
    else:
        raise NotNow(f"unknown learner {algo!r}; the learners are q and dqn")
    return result


class Operator:
    """Results, the plan in force and where it went; the console's state that is not on screen."""

    def __init__(self) -> None:
        self.results: dict[str, TrainResult] = {}
        """The latest result of each learner."""
        self.trained_on: dict[str, int] = {}
        """The course revision each learner's result was trained on."""
        self.current: str | None = None
        """The learner whose result is the current plan."""
        self.plan: Plan | None = None
        """The last plan published (its id and revision carry over to replans)."""
        self.blob_url: str | None = None
        """The blob the plan went to (POST once, PUT after)."""
        self.publish_status: dict[str, str] = {}
        """Each target's last outcome, as shown on the Result tab."""

    # -- results ------------------------------------------------------------------------------
    def record(self, result: TrainResult, trained_on: int) -> None:
        """Make ``result`` the current one, trained on course revision ``trained_on``."""
        self.trained_on[result.algo] = trained_on
        self.results[result.algo] = result
        self.current = result.algo

    def current_result(self) -> TrainResult | None:
        """The current learner's result, if any."""
        return self.results.get(self.current or "")

    def stale(self, algo: str, revision: int) -> bool:
        """Whether ``algo``'s result was trained on another course revision than ``revision``."""
        return self.trained_on.get(algo) != revision

    # -- plans --------------------------------------------------------------------------------
    def plan_to_publish(self, revision: int, settings: ConsoleSettings) -> Plan:
        """A new plan from the current result; NotNow says why there is none to publish."""
        result = self.current_result()
        if result is None or result.path is None:
            raise NotNow("no plan to publish: train first (1 or 2)")
        if self.stale(result.algo, revision):
            raise NotNow("the course changed since training: retrain before publishing")
        if not (settings.mqtt or settings.jsonblob):
            raise NotNow("nowhere to publish: set a broker or jsonblob URL (o)")
        # result.course is the course as it is now (not stale), validated when training began
        self.plan = Plan.for_path(result.course, result.path, algo=result.algo, robot_id=settings.robot)
        return self.plan

    def blocked(self, view: RobotView | None, obstacles: AbstractSet[Cell]) -> bool:
        """Whether ``view``'s robot is driving our plan and ``obstacles`` now block it."""
        plan = self.plan
        if view is None or plan is None or view.state != "driving" or view.plan_id != plan.plan_id:
            return False
        return any(cell in obstacles for cell in directions_to_cells(plan.start_cell, plan.directions))

    def replan_course(self, draft: Course, view: RobotView | None) -> Course:
        """The course to replan on: the draft, from the robot's next cell; NotNow if no replan fits."""
        if self.plan is None or view is None or view.cell is None:
            raise NotNow("nothing to replan: publish a plan to a robot first")
        start = view.next_cell or view.cell
        try:
            return draft.with_changes(source=start)
        except GridcourierError as exc:
            raise NotNow(f"cannot replan from {list(start)}: {exc}") from exc

    def replanned(self, result: TrainResult) -> Plan:
        """Revision n+1 of the plan, along ``result``'s path from the robot's next cell."""
        if result.path is None or self.plan is None:
            raise NotNow("replanning found no path")
        fresh = Plan.for_path(result.course, result.path, algo=result.algo, robot_id=self.plan.robot_id)
        plan, now = self.plan, utc_now_iso()

        def revision(**reference: Any) -> Plan:
            return replace(plan, directions=fresh.directions, revision=plan.revision + 1,
                           start=result.course.source, heading=None, algo=result.algo, created_at=now,
                           **reference)

        try:
            # the revision names the floor the first one did: what the draft has more in the way
            # (an obstacle marked, what held a robot up) is gone round, and a robot that knows
            # its own course checks the route on it all the same
            self.plan = revision()
        except GridcourierError:
            # the route crosses a cell that floor blocks (the draft freed it): it is a plan for
            # the draft's floor, the course it was learned on (with the robot's next cell as source)
            floor, digest = course_reference(result.course)
            self.plan = revision(course=floor, course_digest=digest)
        return self.plan

    # -- publishing ---------------------------------------------------------------------------
    def settings_changed(self, old: ConsoleSettings, new: ConsoleSettings) -> None:
        """Forget the blob when the jsonblob URL changes (the next publish POSTs a new one)."""
        if new.jsonblob != old.jsonblob:
            self.blob_url = None

    async def publish(self, plan: Plan, settings: ConsoleSettings,
                      watcher: RobotWatcher | None = None) -> AsyncIterator[Outcome]:
        """Sign (with a key file) and publish ``plan``; yields each target's outcome in turn.

        Over MQTT it uses the watcher's connection when it is up, else a connection of its own.
        """
        if settings.key_file:
            try:
                plan = sign(plan, load_key(settings.key_file))
            except GridcourierError as exc:
                yield self._outcome(Outcome("signing", False, str(exc)))
                return
        if settings.mqtt:
            try:
                if watcher is not None and watcher.connected:
                    await watcher.publish_plan(plan, settings.robot)
                else:
                    await publish_mqtt(plan, settings.mqtt, settings.robot, ca_file=settings.ca_file or None)
                yield self._outcome(Outcome("mqtt", True, f"plan {plan.plan_id[:8]} r{plan.revision} "
                                                          f"retained for {settings.robot}"))
            except (PublishError, GridcourierError) as exc:
                yield self._outcome(Outcome("mqtt", False, str(exc)))
        if settings.jsonblob:
            try:
                url = await publish_blob(plan, self.blob_url or settings.jsonblob,
                                         token=os.environ.get("GRIDCOURIER_BLOB_TOKEN") or None)
                self.blob_url = url
                yield self._outcome(Outcome("jsonblob", True, url))
            except (PublishError, GridcourierError) as exc:
                yield self._outcome(Outcome("jsonblob", False, str(exc)))

    def _outcome(self, outcome: Outcome) -> Outcome:
        self.publish_status[outcome.target] = ("ok " if outcome.ok else "FAILED ") + outcome.detail
        if not outcome.ok:
            log.warning("publish to %s failed: %s", outcome.target, outcome.detail)
        return outcome
