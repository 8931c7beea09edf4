"""The console's places and deliveries: go to a place by name, send a job with ``a``, watch it in
the Jobs tab, confirm each stop with ``f`` (a real mosquitto, a simulated robot on it)."""

from __future__ import annotations

import pytest
from console_helpers import text_of, wait_for
from robots import has_event, make_linked, running

from gridcourier.console.app import ConsoleApp
from gridcourier.console.robots import RobotView
from gridcourier.console.settings import ConsoleSettings
from gridcourier.errors import CourseError
from gridcourier.grid import Course
from gridcourier.protocol import RobotEvent, RobotState
from gridcourier.runtime.config import DriveConfig

COURSE = Course(rows=3, cols=5, source=(0, 0), destination=(2, 4), obstacles=frozenset({(1, 1), (1, 2)}),
                places=(("mail room", (0, 3)), ("lab", (2, 3))), name="office")


async def test_go_to_a_place_by_name_and_its_name_is_shown() -> None:
    app = ConsoleApp(COURSE, torch_present=True)
    async with app.run_test(size=(100, 30)) as pilot:
        await pilot.press("g")
        for key in "LAB":  # names match without regard to case
            await pilot.press(key)
        await pilot.press("enter")
        await wait_for(pilot, lambda: app.grid.cursor == (2, 3), 5, "the cursor on the lab")
        assert "[2,3] lab" in text_of(app, "#status")
        await pilot.press("g", "9", ",", "9", "enter")
        await wait_for(pilot, lambda: "outside the 3x5 grid" in " ".join(
            str(n.message) for n in app._notifications), 5, "a warning")
        assert app.grid.cursor == (2, 3)
        # a place cannot be blocked, and the glyph shows it
        await pilot.press("space")
        assert (2, 3) not in app.draft.obstacles
        assert app.grid._glyph((0, 3))[0] == "◆m"


def test_the_draft_keeps_places_through_edits() -> None:
    from gridcourier.console.editing import CourseDraft

    draft = CourseDraft(COURSE)
    draft.toggle_obstacle((2, 0))
    assert draft.course().places == COURSE.places
    with pytest.raises(CourseError, match="is the place 'lab'"):
        draft.toggle_obstacle((2, 3))


def test_the_robot_view_follows_its_job() -> None:
    view = RobotView("r1")
    view.apply(RobotState(state="idle", job_id="j1", stop=1, stops=3, place="lab", waiting="confirm",
                          jobs_queued=2), 1.0)
    assert view.job is not None and (view.job.stop, view.job.waiting, view.job.queued) == (1, "confirm", 2)
    view.apply(RobotEvent(event="job_done", job_id="j1"), 2.0)
    view.apply(RobotState(state="idle"), 2.0)
    assert view.job is None and view.jobs_ended[-1][:2] == ("j1", "job_done")


async def test_a_job_from_the_console_is_driven_and_confirmed_stop_by_stop(broker: int) -> None:
    url = f"mqtt://127.0.0.1:{broker}"
    robot = make_linked("jobs-1", url, course=COURSE,
                        drive=DriveConfig(max_speed_m_s=0.55, turn_speed_m_s=0.35))  # a brisk robot
    async with running([robot]) as (service,):
        app = ConsoleApp(COURSE, settings=ConsoleSettings(mqtt=url, robot="jobs-1"), torch_present=True)
        async with app.run_test(size=(110, 32)) as pilot:
            await wait_for(pilot, lambda: app.watched() is not None and app.watched().cell == (0, 0),  # type: ignore[union-attr]
                           10, "the robot's state")
            await pilot.press("a")
            for key in "mail room,lab":
                await pilot.press("space" if key == " " else "comma" if key == "," else key)
            await pilot.press("enter", "enter")  # to the wait field (confirm), then accept
            await wait_for(pilot, lambda: has_event(service, "arrived_at"), 30, "the first stop",
                           lambda: list(service.events)[-3:])
            await wait_for(pilot, lambda: "WAITING for confirmation" in text_of(app, "#jobs-status"), 5,
                           "the jobs view", lambda: text_of(app, "#jobs-status"))
            assert "stop 1 of 2: mail room" in text_of(app, "#jobs-status")
            assert app.query_one("#side").active == "tab-jobs"  # type: ignore[attr-defined]
            await pilot.press("f")
            await wait_for(pilot, lambda: len([e for e in service.events if e["event"] == "arrived_at"]) == 2,
                           30, "the second stop")
            await wait_for(pilot, lambda: "stop 2 of 2: lab" in text_of(app, "#jobs-status")
                           and "WAITING" in text_of(app, "#jobs-status"), 5, "the jobs view at the lab")
            await pilot.press("f")
            await wait_for(pilot, lambda: has_event(service, "job_done"), 10, "job_done")
            await wait_for(pilot, lambda: "no job" in text_of(app, "#jobs-status")
                           and " done " in text_of(app, "#jobs-status"), 5, "the job listed as done",
                           lambda: text_of(app, "#jobs-status"))
            assert service.cell == (2, 3)


async def test_a_delivery_given_to_the_fleet_from_the_jobs_tab_waits_for_each_confirm(broker: int) -> None:
    import asyncio

    from waiting import until

    from gridcourier.coordinator.service import Coordinator, CoordinatorConfig
    from gridcourier.fleet.instance import parse_text_map
    from gridcourier.mqtt_url import BrokerAddress

    url = f"mqtt://127.0.0.1:{broker}"
    rows = ["".join("#" if (r, c) in COURSE.obstacles else "." for c in range(COURSE.cols))
            for r in range(COURSE.rows)]
    coordinator = Coordinator(parse_text_map("\n".join(rows)), CoordinatorConfig(robots=frozenset({"fj-1"})))
    serving = asyncio.create_task(coordinator.run(BrokerAddress.parse(url)))
    robot = make_linked("fj-1", url, course=COURSE,
                        drive=DriveConfig(max_speed_m_s=0.55, turn_speed_m_s=0.35))  # a brisk robot
    try:
        async with running([robot]) as (service,):
            await until(lambda: coordinator.core.names == ["fj-1"], 20, "the robot joined the fleet")
            app = ConsoleApp(COURSE, settings=ConsoleSettings(mqtt=url, robot="fj-1", fleet="fleet"),
                             torch_present=True)
            async with app.run_test(size=(110, 32)) as pilot:
                await wait_for(pilot, lambda: app.watched() is not None, 10, "the robot's state")
                await pilot.press("a")
                for key in "mail room,lab":
                    await pilot.press("space" if key == " " else "comma" if key == "," else key)
                await pilot.press("enter", "enter")  # waits: confirm at both stops
                jobs = lambda: text_of(app, "#jobs-status")  # noqa: E731
                await wait_for(pilot, lambda: "WAITING for confirmation" in jobs(), 60,
                               "the robot waiting at the pickup", jobs)
                assert service.cell == (0, 3) and "given to fleet fleet" in jobs() and "queued" in jobs()
                await pilot.press("f")
                await wait_for(pilot, lambda: service.cell == (2, 3) and "WAITING" in jobs(), 60,
                               "the robot waiting at the drop-off", jobs)
                assert "done" not in jobs()  # not before its confirm
                await pilot.press("f")
                await wait_for(pilot, lambda: "done by fj-1" in jobs(), 30, "the delivery done", jobs)
                fleet = lambda: text_of(app, "#fleet-status")  # noqa: E731
                await wait_for(pilot, lambda: "1 done" in fleet() and ">fj-1 at [2, 3]" in fleet(), 30,
                               "the Fleet tab", fleet)
    finally:
        serving.cancel()
        await asyncio.gather(serving, return_exceptions=True)


async def test_the_watched_fleet_robot_s_released_moves_and_horizon_are_drawn_as_its_route() -> None:
    from gridcourier.protocol import FleetRobot, FleetState

    app = ConsoleApp(COURSE, settings=ConsoleSettings(robot="fj-1", fleet="fleet"), torch_present=True)
    async with app.run_test(size=(110, 32)) as pilot:
        def state(*horizon: tuple[int, int]) -> FleetState:
            return FleetState(name="fleet", robots={"fj-1": FleetRobot(cell=(0, 0), released=((0, 1),),
                                                                       horizon=horizon)})

        app.fleet_state = state((0, 2), (0, 3))
        app._show_fleet()
        await wait_for(pilot, lambda: set(app.grid.overlay.legs) == {(0, 0), (0, 1), (0, 2)}, 5,
                       "the route drawn", lambda: app.grid.overlay.legs)
        assert ">fj-1 at [0, 0]: 1 released, 2 planned" in text_of(app, "#fleet-status")
        for hostile in (state((2, 4)), state((0, 2), (0, 9))):  # a jump; a cell off this course
            app.fleet_state = hostile
            assert app.fleet_route() == []
        app._show_fleet()
        await wait_for(pilot, lambda: not app.grid.overlay.legs, 5, "nothing drawn for them")
