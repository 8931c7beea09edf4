"""A delivery end to end: ``gridcourier deliver`` learns the legs and sends the job over a real
mosquitto; ``gridcourier runtime`` (the simulated robot, a process of its own) drives it, and is
restarted part way between two stops."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import pytest

pytestmark = pytest.mark.skipif(shutil.which("mosquitto_sub") is None, reason="mosquitto-clients missing")
EXE = str(Path(sys.executable).parent / "gridcourier")

COURSE = {"rows": 3, "cols": 5, "source": [0, 0], "destination": [2, 4], "obstacles": [[1, 1], [1, 2]],
          "places": {"mail room": [0, 3], "lab": [2, 3], "desk": [2, 0]}}

CONFIG = """robot_id = "dl1"
backend = "sim"
state_file = "{state}"
course_file = "{course}"
telemetry_hz = 2
[drive]
max_speed_m_s = 0.6
turn_speed_m_s = 0.4
"""


def start_runtime(broker: int, config: Path) -> subprocess.Popen[str]:
    return subprocess.Popen([EXE, "runtime", "--config", str(config), "--mqtt", f"mqtt://127.0.0.1:{broker}"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def wait_online(broker: int) -> None:
    """Until the robot's retained availability says online (mosquitto_sub -C 1 waits for it)."""
    for _ in range(20):
        done = subprocess.run(["mosquitto_sub", "-h", "127.0.0.1", "-p", str(broker), "-t",
                               "gridcourier/dl1/availability", "-C", "1", "-W", "10"],
                              capture_output=True, text=True, check=False)
        if done.stdout.strip() == "online":
            return
    raise AssertionError("the robot never came online")


def lines(stream: IO[str]) -> Iterator[dict[str, object]]:
    for line in stream:
        yield json.loads(line)


def confirm(broker: int, stop: int) -> None:
    done = subprocess.run([EXE, "cmd", "confirm", "--mqtt", f"mqtt://127.0.0.1:{broker}", "--robot", "dl1",
                           "--stop", str(stop)], capture_output=True, text=True, check=False, timeout=30)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == {"robot_id": "dl1", "command": "confirm", "sent": True, "stop": stop,
                                       "answer": "accepted"}


@pytest.mark.slow
def test_a_three_stop_job_over_mqtt_survives_a_runtime_restart_between_stops(broker: int,
                                                                          tmp_path: Path) -> None:
    course = tmp_path / "building.json"
    course.write_text(json.dumps(COURSE))
    config = tmp_path / "runtime.toml"
    config.write_text(CONFIG.format(state=tmp_path / "state.json", course=course))
    robot = start_runtime(broker, config)
    follow = None
    try:
        wait_online(broker)
        follow = subprocess.Popen([EXE, "deliver", str(course), "--stops", "mail room,lab,2,0", "--mqtt",
                                   f"mqtt://127.0.0.1:{broker}", "--robot", "dl1", "--follow",
                                   "--timeout", "120"],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert follow.stdout is not None
        seen: list[dict[str, object]] = []
        restarted = False
        for message in lines(follow.stdout):
            seen.append(message)
            event = message.get("event")
            if event == "sent":
                assert message["start_from"] == "robot state" and message["start"] == [0, 0]
                assert [s["cell"] for s in message["stops"]] == [[0, 3], [2, 3], [2, 0]]  # type: ignore[index]
            elif event == "arrived_at":
                confirm(broker, int(message["stop"]))  # type: ignore[call-overload]
            elif event == "move_done" and not restarted and any(m.get("stop") == 0 for m in seen
                                                                    if m.get("event") == "arrived_at"):
                # between stop 0 and stop 1, part way along the leg: the runtime is restarted
                robot.send_signal(signal.SIGTERM)
                _, err = robot.communicate(timeout=15)
                assert robot.returncode == 0, err
                robot = start_runtime(broker, config)
                restarted = True
        assert follow.wait(timeout=30) == 0, follow.stderr.read() if follow.stderr else ""
        # the retained state follows the job_done event within the state loop's tenth of a second
        for _ in range(50):
            state = json.loads(subprocess.run(["mosquitto_sub", "-h", "127.0.0.1", "-p", str(broker), "-t",
                                               "gridcourier/dl1/state", "-C", "1", "-W", "10"],
                                              capture_output=True, text=True, check=True).stdout)
            if state.get("job_id") is None:
                break
            time.sleep(0.05)
        assert state["cell"] == [2, 0] and state.get("job_id") is None
    finally:
        for proc in (robot, follow):
            if proc is not None and proc.poll() is None:
                proc.kill()
    arrived = [m["stop"] for m in seen if m.get("event") == "arrived_at"]
    assert restarted and arrived == [0, 1, 2], [m.get("event") for m in seen]
    assert [m["place"] for m in seen if m.get("event") == "arrived_at"] == ["mail room", "lab", "desk"]
    assert seen[-1]["event"] == "job_done"
    resumed = [m for m in seen if m.get("event") == "plan_accepted" and m.get("resumed_from")]
    assert resumed, "the leg was not taken up from where the restart left it"



async def test_per_stop_waits_and_a_prepared_job_sent_later(broker: int, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    """Per-stop waits existed on the wire, but deliver could not set them, and a job written earlier
    (deliver --out) could not be sent."""
    import asyncio

    from robots import make_linked, running
    from waiting import until

    from gridcourier.grid import Course
    from gridcourier.launch.main import main

    course_file = tmp_path / "building.json"
    course_file.write_text(json.dumps(COURSE))
    job_file = tmp_path / "job.json"
    assert main(["deliver", str(course_file), "--stops", "mail room,lab", "--wait", "0,confirm",
                 "--robot", "dl2", "--out", str(job_file), "--json"]) == 0
    written = json.loads(capsys.readouterr().out)
    assert [s["wait"] for s in written["stops"]] == [0.0, "confirm"]
    assert main(["deliver", str(course_file), "--stops", "mail room,lab", "--wait", "confirm,10,0",
                 "--out", str(job_file)]) == 2
    assert "3 waits for 2 stops" in capsys.readouterr().err
    assert main(["deliver", str(course_file), "--job", str(job_file), "--out", str(job_file)]) == 2
    assert "no COURSE" in capsys.readouterr().err
    url = f"mqtt://127.0.0.1:{broker}"
    robot = make_linked("dl2", url, course=Course.from_dict(COURSE), state_file=str(tmp_path / "state.json"))
    async with running([robot]):
        service = robot.service
        status = await asyncio.to_thread(main, ["deliver", "--job", str(job_file), "--mqtt", url, "--json"])
        sent = json.loads(capsys.readouterr().out)
        assert status == 0 and sent["answer"] == "accepted" and sent["job_id"] != written["job_id"]
        await until(lambda: any(e["event"] == "arrived_at" and e.get("stop") == 1 for e in service.events),
                    60, "the second stop")
        arrived = [e for e in service.events if e["event"] == "arrived_at"]
        assert [(e["place"], e["waiting"]) for e in arrived] == [("mail room", "time"), ("lab", "confirm")]
