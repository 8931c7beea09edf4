"""``gridcourier runtime`` as a process: mosquitto_sub/mosquitto_pub talk to it, SIGTERM stops it."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from gridcourier.errors import ConfigError
from gridcourier.runtime.config import load_runtime_config

pytestmark = pytest.mark.skipif(shutil.which("mosquitto_sub") is None, reason="mosquitto-clients missing")
EXE = str(Path(sys.executable).parent / "gridcourier")



def sub_once(port: int, topic: str, count: int = 1, timeout_s: int = 10) -> list[str]:
    done = subprocess.run(["mosquitto_sub", "-h", "127.0.0.1", "-p", str(port), "-t", topic, "-C", str(count),
                           "-W", str(timeout_s)], capture_output=True, text=True, check=False)
    return done.stdout.splitlines()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_runtime_drives_a_plan_and_stops_cleanly_on_a_signal(broker: int, tmp_path: Path,
                                                             sig: signal.Signals) -> None:
    course = tmp_path / "c.json"
    course.write_text('{"rows": 2, "cols": 3, "source": [1, 0], "destination": [1, 2]}')
    proc = subprocess.Popen([EXE, "runtime", "--backend", "sim", "--mqtt", f"mqtt://127.0.0.1:{broker}",
                             "--robot", "bot7", "--course", str(course)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert sub_once(broker, "gridcourier/bot7/availability") == ["online"]
        state = json.loads(sub_once(broker, "gridcourier/bot7/state")[0])
        assert state["cell"] == [1, 0] and state["version"] == 1
        # the retained availability comes first: the subscription is live before the plan goes
        events = subprocess.Popen(["mosquitto_sub", "-h", "127.0.0.1", "-p", str(broker), "-q", "1",
                                   "-t", "gridcourier/bot7/availability", "-t", "gridcourier/bot7/event",
                                   "-C", "5", "-W", "20"],
                                  stdout=subprocess.PIPE, text=True)
        assert events.stdout is not None and events.stdout.readline().strip() == "online"
        subprocess.run(["mosquitto_pub", "-h", "127.0.0.1", "-p", str(broker), "-q", "1",
                        "-t", "gridcourier/bot7/plan", "-m", '{"array": ["2", "2"]}'], check=True)
        out, _ = events.communicate(timeout=25)
        names = [json.loads(line)["event"] for line in out.splitlines()]
        assert names == ["plan_accepted", "move_done", "move_done", "arrived"]
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=10)
        assert proc.returncode == 0, err
        assert sub_once(broker, "gridcourier/bot7/availability") == ["offline"]
    finally:
        if proc.poll() is None:
            proc.kill()


def test_runtime_config_file_and_overrides(tmp_path: Path) -> None:
    conf = tmp_path / "runtime.toml"
    conf.write_text('robot_id = "from-file"\nstart_heading = "down"\n[drive]\nloop_hz = 100\n'
                    '[pins]\nhardware_pwm = false\nena = 22\nenb = 23\n')
    config = load_runtime_config(str(conf), robot_id="from-flag")
    assert config.robot_id == "from-flag" and config.start_heading == 3
    assert config.drive.loop_hz == 100 and config.pins.ena == 22


@pytest.mark.parametrize(("text", "message"), [
    ("robot_id = 'a/b'", "robot id must be 1-64 printable characters without"),
    ("[drive]\nloop_hz = 0", "loop_hz must be positive, got 0"),
    ("[drive]\nwheel = 3", "[drive] has unknown key 'wheel'"),
    ("speed = 3", "config has unknown key 'speed'"),
    ("mqtt_url = 'http://x'", "mqtt_url must start with mqtt:// or mqtts://"),
    ("start_cell = [1]", "start_cell must be a [row, col] pair"),
    ("robot_id = ", "is not valid TOML"),
])
def test_runtime_config_errors_name_the_field(tmp_path: Path, text: str, message: str) -> None:
    conf = tmp_path / "bad.toml"
    conf.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_runtime_config(str(conf))
    assert message in str(info.value)


def test_runtime_cli_bad_config_exits_2(tmp_path: Path) -> None:
    conf = tmp_path / "bad.toml"
    conf.write_text("[pins]\nena = 99\n")
    done = subprocess.run([EXE, "runtime", "--config", str(conf)], capture_output=True, text=True,
                          check=False, timeout=30)
    assert done.returncode == 2
    assert "ena must be a BCM GPIO number 0-27, got 99" in done.stderr and done.stderr.count("\n") == 1


def test_runtime_pigpio_without_daemon_exits_nonzero(tmp_path: Path) -> None:
    conf = tmp_path / "pi.toml"
    conf.write_text("pigpio_port = 1\n")
    done = subprocess.run([EXE, "runtime", "--config", str(conf), "--backend", "pigpio"],
                          capture_output=True, text=True, check=False, timeout=60)
    assert done.returncode == 2
    assert "cannot connect to pigpiod at 127.0.0.1:1" in done.stderr


def test_example_config_loads() -> None:
    example = Path(__file__).resolve().parents[1] / "examples" / "runtime.toml"
    config = load_runtime_config(str(example))
    assert config.backend == "auto" and config.robot_id == "courier-1"


def test_runtime_speaks_vda5050_and_its_last_will_says_connection_broken(broker: int) -> None:
    """``--vda5050``: ONLINE (retained) once connected; killed, the broker says CONNECTIONBROKEN."""
    from vda_master import schema_problems

    office = Path(__file__).resolve().parents[1] / "examples" / "office.json"
    proc = subprocess.Popen([EXE, "runtime", "--backend", "sim", "--mqtt", f"mqtt://127.0.0.1:{broker}",
                             "--robot", "bot8", "--course", str(office), "--vda5050", "acme/bot8"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    watch = subprocess.Popen(["mosquitto_sub", "-h", "127.0.0.1", "-p", str(broker), "-q", "1",
                              "-t", "uagv/v2/acme/bot8/connection", "-C", "2", "-W", "30"],
                             stdout=subprocess.PIPE, text=True)
    try:
        assert watch.stdout is not None
        online = json.loads(watch.stdout.readline())  # the retained ONLINE, or the live one
        assert online["connectionState"] == "ONLINE" and not schema_problems("connection", online)
        sheet = json.loads(sub_once(broker, "uagv/v2/acme/bot8/factsheet")[0])  # retained
        assert not schema_problems("factsheet", sheet) and sheet["serialNumber"] == "bot8"
        proc.kill()  # no clean exit: the broker sends the last will
        out, _ = watch.communicate(timeout=30)
        broken = json.loads(out.splitlines()[0])
        assert broken["connectionState"] == "CONNECTIONBROKEN" and not schema_problems("connection", broken)
        assert json.loads(sub_once(broker, "uagv/v2/acme/bot8/connection")[0])["connectionState"] == \
            "CONNECTIONBROKEN"  # retained for a master that comes later
    finally:
        for p in (proc, watch):
            if p.poll() is None:
                p.kill()
