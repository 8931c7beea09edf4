"""The systemd unit verifies and is hardened; sd_notify reaches a notify socket."""

from __future__ import annotations

import re
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from gridcourier.runtime.link.systemd import notify, watchdog_interval_s

UNIT = Path(__file__).resolve().parents[1] / "systemd" / "gridcourier-runtime.service"
needs_systemd = pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                                   reason="systemd-analyze is not installed")


def _unit_here(tmp_path: Path) -> Path:
    """The unit with this machine's executables (the GPIO daemons it wants need not exist)."""
    exe = Path(sys.executable).parent / "gridcourier"
    text = UNIT.read_text().replace("/opt/gridcourier/.venv/bin/gridcourier", str(exe))
    unit = tmp_path / UNIT.name
    unit.write_text(text)
    return unit


def test_the_example_config_keeps_its_state_where_the_unit_lets_it_write() -> None:
    from gridcourier.runtime.config import load_runtime_config

    config = load_runtime_config(str(UNIT.parents[1] / "examples" / "runtime.toml"))
    assert config.state_file == "/var/lib/gridcourier/state.json"   # StateDirectory=gridcourier
    assert "StateDirectory=gridcourier" in UNIT.read_text()


def test_unit_has_the_required_settings() -> None:
    text = UNIT.read_text()
    for line in ("Type=notify", "WatchdogSec=", "Restart=on-failure", "After=pigpiod.service rgpiod.service",
                 "ExecStopPost=/opt/gridcourier/.venv/bin/gridcourier motors-off --config "):
        assert line in text
    # no hard dependency on either GPIO daemon, and no pigpio-only command to zero the pins
    assert "Requires=" not in text and "pigs" not in text and "--backend" not in text


@needs_systemd
def test_systemd_analyze_verify(tmp_path: Path) -> None:
    unit = _unit_here(tmp_path)
    done = subprocess.run(["systemd-analyze", "verify", unit.name], cwd=tmp_path, capture_output=True,
                          text=True, check=False)
    assert done.returncode == 0, done.stderr
    assert "gridcourier-runtime.service" not in done.stderr, done.stderr


@needs_systemd
@pytest.mark.parametrize("lgpio_local", [False, True], ids=["daemon-backends", "lgpio-local"])
def test_exposure_score_is_at_most_4(tmp_path: Path, lgpio_local: bool) -> None:
    """Both ways the unit runs: a GPIO daemon over a socket (pigpio, rgpiod), or lg in the process
    with the drop-in that opens /dev/gpiochip0 (and no other device) to it."""
    unit = _unit_here(tmp_path)
    if lgpio_local:
        drop_in = tmp_path / f"{unit.name}.d"
        drop_in.mkdir()
        text = (UNIT.parent / f"{UNIT.name}.d" / "lgpio-local.conf").read_text()
        assert "DeviceAllow=/dev/gpiochip0 rw" in text and "DevicePolicy=closed" in text
        (drop_in / "lgpio-local.conf").write_text(text)
        verified = subprocess.run(["systemd-analyze", "verify", unit.name], cwd=tmp_path, capture_output=True,
                                  text=True, check=False)
        assert verified.returncode == 0 and unit.name not in verified.stderr, verified.stderr
    done = subprocess.run(["systemd-analyze", "security", "--offline=true", unit.name], cwd=tmp_path,
                          capture_output=True, text=True, check=False)
    found = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", done.stdout)
    assert found, done.stdout + done.stderr
    assert float(found.group(1)) <= 4.0, done.stdout[-600:]


def test_notify_sends_to_the_notify_socket(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "notify.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as server:
        server.bind(str(path))
        monkeypatch.setenv("NOTIFY_SOCKET", str(path))
        assert notify("READY=1")
        assert server.recv(64) == b"READY=1"
    monkeypatch.delenv("NOTIFY_SOCKET")
    assert notify("READY=1") is False


def test_watchdog_interval(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("WATCHDOG_USEC", "5000000")
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    assert watchdog_interval_s() == 2.5
    monkeypatch.setenv("WATCHDOG_PID", "1")
    assert watchdog_interval_s() is None
    monkeypatch.delenv("WATCHDOG_USEC")
    assert watchdog_interval_s() is None


def _syscalls(group: str) -> set[str]:
    """The system calls of a ``@group`` (or the one named), as this systemd defines them."""
    if not group.startswith("@"):
        return {group}
    done = subprocess.run(["systemd-analyze", "syscall-filter", group], capture_output=True, text=True,
                          check=True)
    out: set[str] = set()
    for line in done.stdout.splitlines()[1:]:
        name = line.strip()
        if name and not name.startswith("#"):
            out |= _syscalls(name)
    return out


@needs_systemd
def test_the_system_call_filter_lets_the_runtime_do_what_it_does() -> None:
    """systemd's rule: the first SystemCallFilter= line sets the default (an allow list: all else
    kills), later lines take calls out (``~``) or put them back. What the runtime calls must be
    allowed: setpriority (the plan checker's nice 10), clone/execve (it spawns the checker)."""
    lines = [line.split("=", 1)[1] for line in UNIT.read_text().splitlines()
             if line.startswith("SystemCallFilter=")]
    allowed: set[str] = set()
    for i, line in enumerate(lines):
        deny = line.startswith("~")
        calls = set().union(*(_syscalls(g) for g in line.lstrip("~").split()))
        if i == 0:
            assert not deny
            allowed = calls
        elif deny:
            allowed -= calls
        else:
            allowed |= calls
    for call in ("setpriority", "getpriority", "clone", "execve", "socket", "connect"):
        assert call in allowed, call
    for call in ("reboot", "mount", "ptrace", "setrlimit"):
        assert call not in allowed, call


SYSTEMD = UNIT.parent


@needs_systemd
def test_the_blob_server_unit_and_the_signed_plans_drop_in_verify(tmp_path: Path) -> None:
    exe = str(Path(sys.executable).parent / "gridcourier")
    for name in ("gridcourier-blob-server.service",):
        (tmp_path / name).write_text((SYSTEMD / name).read_text().replace(
            "/opt/gridcourier/.venv/bin/gridcourier", exe))
    unit = _unit_here(tmp_path)
    drop_in = tmp_path / f"{unit.name}.d"
    drop_in.mkdir()
    text = (SYSTEMD / f"{UNIT.name}.d" / "signed-plans.conf").read_text()
    assert "LoadCredential=plan.key:" in text and "\nExecStart" not in text
    (drop_in / "signed-plans.conf").write_text(text.replace("/opt/gridcourier/.venv/bin/gridcourier", exe))
    for name in ("gridcourier-blob-server.service", unit.name):
        done = subprocess.run(["systemd-analyze", "verify", name], cwd=tmp_path, capture_output=True,
                              text=True, check=False)
        assert done.returncode == 0, done.stderr
        assert name not in done.stderr, done.stderr
    score = subprocess.run(["systemd-analyze", "security", "--offline=true",
                            "gridcourier-blob-server.service"],
                           cwd=tmp_path, capture_output=True, text=True, check=False)
    found = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", score.stdout)
    assert found and float(found.group(1)) <= 4.0, score.stdout[-400:]


@pytest.mark.skipif(shutil.which("systemd-sysusers") is None, reason="systemd-sysusers is not installed")
def test_the_sysusers_file_makes_the_service_user(tmp_path: Path) -> None:
    root = tmp_path / "root"
    (root / "etc").mkdir(parents=True)
    done = subprocess.run(["systemd-sysusers", f"--root={root}", str(SYSTEMD / "gridcourier.sysusers.conf")],
                          capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    users = [line.split(":") for line in (root / "etc" / "passwd").read_text().splitlines()]
    ours = [u for u in users if u[0] == "gridcourier"]
    assert ours and int(ours[0][2]) < 1000 and ours[0][5] == "/var/lib/gridcourier"
    for unit in ("gridcourier-runtime.service", "gridcourier-blob-server.service"):
        assert "User=gridcourier" in (SYSTEMD / unit).read_text()


def test_the_mosquitto_snippet_runs_and_its_acl_keeps_robots_to_their_own_topics(tmp_path: Path) -> None:
    import asyncio
    import getpass

    import aiomqtt
    from mosquitto import mosquitto

    passwd = tmp_path / "passwd"
    for user in ("courier-1", "courier-2", "operator", "fleet"):
        subprocess.run(["mosquitto_passwd", "-b", *(["-c"] if user == "courier-1" else []), str(passwd), user,
                        f"pw-{user}"], check=True, capture_output=True)
    passwd.chmod(0o600)
    acl = tmp_path / "acl"
    acl.write_text((SYSTEMD / "mosquitto-gridcourier.acl").read_text())
    acl.chmod(0o600)
    conf = (SYSTEMD / "mosquitto-gridcourier.conf").read_text()
    assert "set_tcp_nodelay true" in conf
    conf = (conf.replace("listener 1883", "listener {port} 127.0.0.1")
            .replace("/etc/mosquitto/gridcourier.passwd", str(passwd))
            .replace("/etc/mosquitto/gridcourier.acl", str(acl))
            .replace("persistence true", f"persistence true\npersistence_location {tmp_path}/")
            # run as this user (as root, mosquitto would drop to "mosquitto", who cannot read tmp_path)
            + f"\nuser {getpass.getuser()}\n")

    async def check(port: int) -> dict[str, bool]:
        got: dict[str, bool] = {}

        def login(user: str) -> aiomqtt.Client:
            return aiomqtt.Client("127.0.0.1", port, username=user, password=f"pw-{user}")

        async def hears(user: str, topic: str, by: str = "operator") -> bool:
            async with aiomqtt.Client("127.0.0.1", port, username=user, password=f"pw-{user}") as listener:
                await listener.subscribe(topic, qos=1)
                async with aiomqtt.Client("127.0.0.1", port, username=by, password=f"pw-{by}") as op:
                    await op.publish(topic, b"x", qos=1)
                try:
                    async with asyncio.timeout(1.0):  # a denied subscription hears nothing: a bound
                        async for _ in listener.messages:
                            return True
                except TimeoutError:
                    return False
            return False

        got["own plan"] = await hears("courier-1", "gridcourier/courier-1/plan")
        got["another's plan"] = await hears("courier-1", "gridcourier/courier-2/plan")
        got["own job"] = await hears("courier-1", "gridcourier/courier-1/job")
        got["own cmd"] = await hears("courier-1", "gridcourier/courier-1/cmd")
        got["another's cmd"] = await hears("courier-1", "gridcourier/courier-2/cmd")
        # the fleet: releases from the coordinator's login, robots' reports to it, its state to the console
        got["own release"] = await hears("courier-1", "gridcourier/courier-1/release", by="fleet")
        got["another's release"] = await hears("courier-1", "gridcourier/courier-2/release", by="fleet")
        got["fleet hears states"] = await hears("fleet", "gridcourier/courier-2/state", by="courier-2")
        got["console hears the fleet"] = await hears("operator", "gridcourier-fleet/fleet/state", by="fleet")
        got["fleet hears tasks"] = await hears("fleet", "gridcourier-fleet/fleet/tasks")
        # VDA 5050: a robot whose serial is its id reads its own order, writes its own state
        got["own vda order"] = await hears("courier-1", "uagv/v2/acme/courier-1/order", by="fleet")
        got["another's vda order"] = await hears("courier-1", "uagv/v2/acme/courier-2/order", by="fleet")
        got["own vda state"] = await hears("fleet", "uagv/v2/acme/courier-1/state", by="courier-1")
        got["another's vda state"] = await hears("fleet", "uagv/v2/acme/courier-2/state", by="courier-1")
        # Home Assistant: a robot writes its own device config and nothing else under homeassistant/
        async with login("operator") as op:
            await op.subscribe("homeassistant/#", qos=1)
            async with login("courier-1") as bot:
                for where in ("device/gridcourier_courier-1", "device/gridcourier_courier-2",
                              "sensor/another_integration"):
                    await bot.publish(f"homeassistant/{where}/config", b"{}", qos=1)
                await bot.publish("homeassistant/end", b"", qos=1)  # denied too: a mark to stop at
            async with login("operator") as op2:
                await op2.publish("homeassistant/end", b"end", qos=1)
            written = []
            async with asyncio.timeout(10):
                async for msg in op.messages:
                    if str(msg.topic) == "homeassistant/end":
                        break
                    written.append(str(msg.topic))
        got["own device config"] = written == ["homeassistant/device/gridcourier_courier-1/config"]
        # the broker refuses a packet larger than a robot takes (the sender is disconnected)
        from gridcourier.protocol import MAX_PLAN_BYTES

        async with login("courier-1") as bot:
            await bot.subscribe("gridcourier/courier-1/plan", qos=1)
            async with login("operator") as op:
                await op.publish("gridcourier/courier-1/plan", b"x" * MAX_PLAN_BYTES, qos=1)
            try:
                async with login("operator") as op:
                    await op.publish("gridcourier/courier-1/plan", b"y" * (MAX_PLAN_BYTES + 8192), qos=1,
                                     timeout=5)
                got["oversized refused"] = False
            except aiomqtt.MqttError:
                got["oversized refused"] = True
            async with asyncio.timeout(10):
                async for msg in bot.messages:
                    got["largest plan passes"] = len(msg.payload) == MAX_PLAN_BYTES  # type: ignore[arg-type]
                    break
        async with aiomqtt.Client("127.0.0.1", port, username="operator", password="pw-operator") as op:
            await op.subscribe("gridcourier/+/state", qos=1)
            for robot in ("courier-1", "courier-2"):
                async with aiomqtt.Client("127.0.0.1", port, username="courier-1",
                                          password="pw-courier-1") as bot:
                    await bot.publish(f"gridcourier/{robot}/state", robot.encode(), qos=1)
            seen = []
            try:
                async with asyncio.timeout(1.0):
                    async for msg in op.messages:
                        seen.append(str(msg.topic))
            except TimeoutError:
                pass
        got["own state"] = "gridcourier/courier-1/state" in seen
        got["another's state"] = "gridcourier/courier-2/state" in seen
        try:
            async with aiomqtt.Client("127.0.0.1", port, username="courier-1", password="wrong"):
                got["wrong password"] = True
        except aiomqtt.MqttError:
            got["wrong password"] = False
        return got

    with mosquitto(tmp_path, conf) as port:
        got = asyncio.run(check(port))
    assert got == {"own plan": True, "another's plan": False, "own job": True, "own cmd": True,
                   "another's cmd": False, "own release": True, "another's release": False,
                   "fleet hears states": True, "console hears the fleet": True, "fleet hears tasks": True,
                   "own vda order": True, "another's vda order": False, "own vda state": True,
                   "another's vda state": False, "own device config": True, "oversized refused": True,
                   "largest plan passes": True, "own state": True, "another's state": False,
                   "wrong password": False}


def test_the_broker_password_comes_from_a_file_of_its_own(tmp_path: Path) -> None:
    """mqtt_url names only the user; the password is read from an owner-only file (a systemd
    credential under the unit's drop-in), and a file others can read is refused."""
    import asyncio
    import getpass

    from mosquitto import mosquitto
    from robots import make_linked, running

    from gridcourier.errors import ConfigError

    drop_in = (SYSTEMD / f"{UNIT.name}.d" / "broker-password.conf").read_text()
    assert "LoadCredential=mqtt.password:" in drop_in
    passwd = tmp_path / "passwd"
    subprocess.run(["mosquitto_passwd", "-b", "-c", str(passwd), "courier-1", "s3cret word"], check=True,
                   capture_output=True)
    passwd.chmod(0o600)
    secret = tmp_path / "mqtt.password"
    secret.write_text("s3cret word\n")
    secret.chmod(0o600)
    conf = (f"listener {{port}} 127.0.0.1\nallow_anonymous false\npassword_file {passwd}\n"
            f"persistence false\nuser {getpass.getuser()}\n")
    with mosquitto(tmp_path, conf) as port:
        url = f"mqtt://courier-1@127.0.0.1:{port}"

        async def connects() -> bool:
            robot = make_linked("courier-1", url, mqtt_password_file=str(secret))
            async with running([robot], timeout_s=10):
                return robot.link is not None and robot.link.subscribed.is_set()

        assert asyncio.run(connects())
        secret.chmod(0o644)

        async def refused() -> None:
            make_linked("courier-1", url, mqtt_password_file=str(secret))

        with pytest.raises(ConfigError, match="chmod 600"):
            asyncio.run(refused())


FLEET_UNIT = UNIT.parent / "gridcourier-fleet.service"


@needs_systemd
def test_the_fleet_coordinators_unit_verifies_and_is_hardened(tmp_path: Path) -> None:
    exe = Path(sys.executable).parent / "gridcourier"
    text = FLEET_UNIT.read_text().replace("/opt/gridcourier/.venv/bin/gridcourier", str(exe))
    assert "fleet serve --mqtt ${FLEET_MQTT}" in text and "--state /var/lib/gridcourier/" in text
    unit = tmp_path / FLEET_UNIT.name
    unit.write_text(text.replace("EnvironmentFile=/etc/gridcourier/fleet.env", "Environment=FLEET_MQTT=mqtt://x"))
    done = subprocess.run(["systemd-analyze", "verify", unit.name], cwd=tmp_path, capture_output=True,
                          text=True, check=False)
    assert done.returncode == 0 and unit.name not in done.stderr, done.stderr
    done = subprocess.run(["systemd-analyze", "security", "--offline=true", unit.name], cwd=tmp_path,
                          capture_output=True, text=True, check=False)
    found = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", done.stdout)
    assert found and float(found.group(1)) <= 4.0, done.stdout[-600:]
