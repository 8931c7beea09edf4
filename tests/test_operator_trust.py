"""Issue 23's robot side: nothing retained or foreign moves a robot, and commands tell the truth.

Each test runs the real broker (mosquitto on a free port) and a simulated robot wired as
``gridcourier runtime`` wires it, and fails without the fix it names.
"""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import aiomqtt
from robots import make_linked, running
from waiting import until

from gridcourier.grid import Course, Direction
from gridcourier.jobs import Job, Stop
from gridcourier.launch.robot import credential_files
from gridcourier.protocol import Command, Plan, utc_now_iso
from gridcourier.runtime.link.mqtt_link import client_id_for
from gridcourier.runtime.service import RobotService

EXE = str(Path(sys.executable).parent / "gridcourier")


def events(service: RobotService, name: str) -> list[dict[str, Any]]:
    return [e for e in service.events if e["event"] == name]


async def publish(port: int, topic: str, payload: bytes, *, retain: bool = False) -> None:
    async with aiomqtt.Client("127.0.0.1", port) as client:
        await client.publish(topic, payload, qos=1, retain=retain)


def line_course() -> Course:
    return Course(rows=1, cols=6, source=(0, 0), destination=(0, 5))


async def test_a_retained_resume_never_undoes_an_estop(tmp_path: Path) -> None:
    """A retained command was acted on again at every reconnect: one retained resume undid the
    e-stop at the next broker restart, and the robot drove on."""
    from mosquitto import Broker

    broker = Broker(tmp_path, persistent=True)
    broker.start()
    try:
        robot = make_linked("r1", broker.url)
        async with running([robot]):
            service, link = robot.service, robot.link
            assert link is not None
            resume = Command(command="resume", id="sneaky").to_json().encode()
            await publish(broker.port, "gridcourier/r1/cmd", resume, retain=True)
            await until(lambda: any(e.get("command_id") == "sneaky" for e in service.events), 10, "resume")
            await publish(broker.port, "gridcourier/r1/cmd", b"estop")
            await until(lambda: service.state == "estop", 10, "the e-stop")
            await asyncio.to_thread(broker.stop)
            await until(lambda: not link.subscribed.is_set(), 30, "the robot to notice")
            await asyncio.to_thread(broker.start)
            await until(lambda: len([e for e in service.events if e.get("command_id") == "sneaky"]) == 2, 30,
                        "the retained resume, handed out again")
            again = [e for e in service.events if e.get("command_id") == "sneaky"][-1]
            assert again["event"] == "command_rejected" and "retained" in again["reason"]
            assert service.state == "estop"
    finally:
        broker.stop()


async def test_every_command_is_answered_with_its_id(broker: int) -> None:
    robot = make_linked("r2", f"mqtt://127.0.0.1:{broker}")
    async with running([robot]):
        service = robot.service
        await publish(broker, "gridcourier/r2/cmd", Command(command="stop", id="c1").to_json().encode())
        await publish(broker, "gridcourier/r2/cmd", Command(command="confirm", id="c2").to_json().encode())
        await until(lambda: {e.get("command_id") for e in service.events} >= {"c1", "c2"}, 10, "two answers")
        answers = {e["command_id"]: e for e in service.events if e.get("command_id")}
        assert answers["c1"]["event"] == "command_accepted" and answers["c1"]["command"] == "stop"
        assert answers["c2"]["event"] == "command_rejected" and "no job" in answers["c2"]["reason"]


def run_cli(*argv: str) -> tuple[int, str, str]:
    done = subprocess.run([EXE, *argv], capture_output=True, text=True, timeout=60, check=False)
    return done.returncode, done.stdout, done.stderr


async def test_cmd_exits_zero_only_when_the_robot_took_it(broker: int) -> None:
    """cmd estop to a mistyped robot printed "sent": true and exited 0; so did a refused confirm."""
    robot = make_linked("r3", f"mqtt://127.0.0.1:{broker}")
    url = f"mqtt://127.0.0.1:{broker}"
    async with running([robot]):
        rc, out, err = await asyncio.to_thread(run_cli, "cmd", "estop", "--mqtt", url, "--robot", "r3")
        assert rc == 0 and json.loads(out)["answer"] == "accepted", err
        assert robot.service.state == "estop"
        rc, out, err = await asyncio.to_thread(run_cli, "cmd", "confirm", "--mqtt", url, "--robot", "r3")
        assert rc == 1 and json.loads(out)["answer"] == "rejected"
        assert err.count("\n") == 1 and "no job" in err
        rc, out, err = await asyncio.to_thread(run_cli, "cmd", "estop", "--mqtt", url, "--robot", "r3-typo",
                                               "--timeout", "1")
        assert rc == 3 and json.loads(out)["answer"] is None
        assert err.count("\n") == 1 and "did not answer" in err


async def test_a_robot_without_a_state_file_takes_no_retained_plan(broker: int) -> None:
    """Without a state file a retained plan was driven again after every restart, silently."""
    plan = Plan(directions=(Direction.RIGHT,), start=(0, 0), created_at=utc_now_iso())
    await publish(broker, "gridcourier/r4/plan", plan.to_json().encode(), retain=True)
    robot = make_linked("r4", f"mqtt://127.0.0.1:{broker}")
    async with running([robot]):
        service = robot.service
        await until(lambda: events(service, "plan_rejected"), 10, "the refusal")
        assert "state file" in events(service, "plan_rejected")[0]["reason"]
        assert service.state == "idle" and service.cell == (0, 0)


def job_on(course: Course, *cells: tuple[int, int], created_at: str | None = None,
           names: tuple[str | None, ...] = ()) -> Job:
    stops, here = [], course.source
    for i, cell in enumerate(cells):
        moves = tuple(Direction.RIGHT for _ in range(cell[1] - here[1]))
        stops.append(Stop(cell=cell, wait="time", wait_s=0.0, directions=moves,
                          name=names[i] if i < len(names) else None))
        here = cell
    return Job(stops=tuple(stops), start=course.source, created_at=created_at or utc_now_iso())


async def test_a_refused_job_stays_refused_across_restarts(broker: int, tmp_path: Path) -> None:
    """A refused job stayed retained, and after a reconnect (or restart) it was taken and driven."""
    course = line_course()
    state = str(tmp_path / "state.json")
    url = f"mqtt://127.0.0.1:{broker}"
    robot = make_linked("r5", url, course=course, state_file=state)
    async with running([robot]):
        service = robot.service
        await publish(broker, "gridcourier/r5/cmd", b"estop")
        await until(lambda: service.state == "estop", 10, "the e-stop")
        service.fault_from_state = "placed by hand: send resume"  # a refusal that later goes away
        job = job_on(course, (0, 2))
        await publish(broker, "gridcourier/r5/job", job.to_json().encode(), retain=True)
        await until(lambda: events(service, "job_rejected"), 10, "the refusal")
    again = make_linked("r5", url, course=course, state_file=state)
    async with running([again]):
        service = again.service
        await until(lambda: events(service, "job_rejected"), 10, "the retained job, refused again")
        assert "refused before" in events(service, "job_rejected")[0]["reason"]
        assert service.jobs.current is None and service.cell == (0, 0)


async def test_a_job_from_the_future_is_refused_and_locks_nothing_out(broker: int, tmp_path: Path) -> None:
    course = line_course()
    robot = make_linked("r6", f"mqtt://127.0.0.1:{broker}", course=course, state_file=str(tmp_path / "s"))
    far = (datetime.now(UTC) + timedelta(days=3650)).strftime("%Y-%m-%dT%H:%M:%S.000Z")
    async with running([robot]):
        service = robot.service
        await publish(broker, "gridcourier/r6/job", job_on(course, (0, 2), created_at=far).to_json().encode())
        await until(lambda: events(service, "job_rejected"), 10, "the refusal")
        assert "after this robot's clock" in events(service, "job_rejected")[0]["reason"]
        await publish(broker, "gridcourier/r6/job", job_on(course, (0, 1)).to_json().encode())
        await until(lambda: events(service, "job_done"), 20, "a job of today, done")


async def test_job_done_comes_after_the_last_arrival_and_names_are_the_robot_s(broker: int,
                                                                                tmp_path: Path) -> None:
    """job_done was published before the last stop's arrived_at; a stop's name was taken as given."""
    course = line_course().with_changes(places=(("dock", (0, 2)),))
    robot = make_linked("r7", f"mqtt://127.0.0.1:{broker}", course=course, state_file=str(tmp_path / "s"))
    async with running([robot]):
        service = robot.service
        lying = job_on(course, (0, 1), names=("dock",))
        await publish(broker, "gridcourier/r7/job", lying.to_json().encode())
        await until(lambda: events(service, "job_rejected"), 10, "the refusal")
        assert "'dock'" in events(service, "job_rejected")[0]["reason"]
        job = job_on(course, (0, 1), (0, 2), names=(None, "dock"))
        await publish(broker, "gridcourier/r7/job", job.to_json().encode())
        await until(lambda: events(service, "job_done"), 20, "the job's end")
        order = [e["event"] for e in service.events if e.get("job_id") == job.job_id]
        assert order[-2:] == ["arrived_at", "job_done"]
        assert [e["place"] for e in events(service, "arrived_at")] == ["0,1", "dock"]


async def test_a_robot_cut_off_from_its_commands_stops_and_says_why(tmp_path: Path) -> None:
    """A robot that no e-stop can reach (its broker gone) drove on to the end of its plan."""
    from mosquitto import Broker

    broker = Broker(tmp_path, persistent=False)
    broker.start()
    try:
        robot = make_linked("r8", broker.url, command_link_timeout_s=0.5,
                            course=Course(rows=1, cols=40, source=(0, 0), destination=(0, 39)))
        async with running([robot]):
            service = robot.service
            plan = Plan(directions=(Direction.RIGHT,) * 39, start=(0, 0), created_at=utc_now_iso())
            await publish(broker.port, "gridcourier/r8/plan", plan.to_json().encode())
            await until(lambda: service.state == "driving", 10, "the drive")
            await asyncio.to_thread(broker.stop)
            await until(lambda: service.state == "stopped", 30, "the stop")
            assert [e for e in events(service, "stopped") if "command link" in e["reason"]]
            assert service.link_problem is not None and service.cell != (0, 39)
            service.submit_plan(Plan(directions=(Direction.RIGHT,), created_at=utc_now_iso()), "mqtt")
            assert "command link" in events(service, "plan_rejected")[-1]["reason"]
            await asyncio.to_thread(broker.start)
            await until(lambda: service.link_problem is None, 30, "the link back")
            assert service.state == "stopped"  # it waits for the operator's resume
    finally:
        broker.stop()


def test_the_client_id_is_unguessable_and_kept(tmp_path: Path) -> None:
    """The command connection's client id was gridcourier-<id>-cmd: any login could take it over."""
    state = str(tmp_path / "state.json")
    first = client_id_for("courier-1", state)
    assert first.startswith("gridcourier-courier-1-") and len(first) == len("gridcourier-courier-1-") + 24
    assert client_id_for("courier-1", state) == first
    assert (tmp_path / "state.json.client-id").stat().st_mode & 0o077 == 0
    assert client_id_for("courier-1", None) != client_id_for("courier-1", None)
    (tmp_path / "state.json.client-id").write_text("gridcourier-courier-1-chosen-by-someone\n")
    assert client_id_for("courier-1", state) != "gridcourier-courier-1-chosen-by-someone"
    (tmp_path / "state.json.client-id").unlink()
    os.mkfifo(tmp_path / "state.json.client-id")  # no hang: it is read through the bounded reader
    assert client_id_for("courier-1", state).startswith("gridcourier-courier-1-")


def test_credentials_come_from_systemd_without_an_execstart_of_their_own(tmp_path: Path) -> None:
    """The drop-ins replaced ExecStart= with --backend pigpio, overriding the config's lgpio/auto."""
    drop_ins = Path(__file__).resolve().parents[1] / "systemd" / "gridcourier-runtime.service.d"
    for name in ("broker-password.conf", "signed-plans.conf"):
        text = (drop_ins / name).read_text()
        assert "LoadCredential=" in text
        assert not [line for line in text.splitlines() if line.startswith("ExecStart")], name
    (tmp_path / "mqtt.password").write_text("pw\n")
    (tmp_path / "plan.key").write_text("k" * 64)
    assert credential_files({"CREDENTIALS_DIRECTORY": str(tmp_path)}) == {
        "mqtt_password_file": str(tmp_path / "mqtt.password"), "plan_key_file": str(tmp_path / "plan.key")}
    assert credential_files({}) == {}


def test_refusals_keep_hostile_ids_and_survive_a_corrupt_file(tmp_path: Path) -> None:
    from gridcourier.runtime.jobs.refusals import MAX_REFUSALS, Refusals, plan_key

    path = tmp_path / "state.json.refused"
    writes: list[Any] = []
    refusals = Refusals(path, writes.append)
    odd = Plan(directions=(Direction.RIGHT,), plan_id="\ud800" + "x" * 5000, created_at="\udfff")
    refusals.add(plan_key(odd), "for a reason \ud800")
    for i in range(MAX_REFUSALS + 5):
        refusals.add(plan_key(Plan(directions=(), plan_id=f"p{i}")), "busy")
    writes[-1]()  # the writer thread's job, done here
    again = Refusals(path)
    assert again.reason(plan_key(Plan(directions=(), plan_id=f"p{MAX_REFUSALS + 4}"))) == "busy"
    assert again.reason(plan_key(odd)) is None  # the oldest went first
    path.write_bytes(b"{not json")
    assert Refusals(path).reason("plan:x") is None
    assert (tmp_path / "state.json.refused.corrupt").exists()
