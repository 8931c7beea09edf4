"""The command in a shell and a service manager: verbosity anywhere, the console's environment on
every command, exit statuses that tell bad input from a network failure, logs the journal suits,
and settings files that stay valid TOML."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tomllib
from pathlib import Path

import aiomqtt
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gridcourier.console.settings import (
    ConsoleSettings,
    config_path,
    load_settings,
    save_settings,
    toml_string,
)

EXE = [sys.executable, "-m", "gridcourier.launch"]


def gc(*argv: str, env: dict[str, str] | None = None, stderr: int | None = None,
       timeout: float = 120) -> subprocess.CompletedProcess[str]:
    """Run the installed command's module in a fresh process."""
    full = {k: v for k, v in os.environ.items() if not k.startswith(("GRIDCOURIER_", "JOURNAL_"))}
    return subprocess.run([*EXE, *argv], capture_output=stderr is None, stderr=stderr, text=True,
                          check=False, timeout=timeout, env=full | (env or {}))


@pytest.fixture
def plan_and_course(tmp_path: Path) -> tuple[str, str]:
    course, plan = tmp_path / "course.json", tmp_path / "plan.json"
    made = gc("course", "new", "--rows", "4", "--cols", "4", "--density", "0", "--out", str(course))
    assert made.returncode == 0, made.stderr
    assert gc("train", str(course), "--algo", "q", "--out", str(plan)).returncode == 0
    return str(plan), str(course)


def drive(plan_and_course: tuple[str, str], *flags: str, before: tuple[str, ...] = (),
          env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    plan, course = plan_and_course
    return gc(*before, "drive", plan, "--course", course, "--backend", "sim", "--json", *flags, env=env)


def test_verbosity_goes_before_or_after_the_subcommand(plan_and_course: tuple[str, str]) -> None:
    quiet = drive(plan_and_course)
    assert quiet.returncode == 0 and quiet.stderr == ""
    for done in (drive(plan_and_course, "-v"), drive(plan_and_course, before=("-v",))):
        assert done.returncode == 0 and " INFO " in done.stderr and " DEBUG " not in done.stderr
    debug = drive(plan_and_course, "-vv")
    assert " DEBUG " in debug.stderr
    assert drive(plan_and_course, "-v", "-q").stderr == ""
    assert json.loads(drive(plan_and_course, "-q").stdout)["arrived"] is True


def test_into_the_journal_info_goes_out_without_a_second_timestamp(
        plan_and_course: tuple[str, str], tmp_path: Path) -> None:
    log = tmp_path / "journal"
    with log.open("w") as stream:
        info = os.fstat(stream.fileno())
        plan, course = plan_and_course
        done = gc("drive", plan, "--course", course, "--backend", "sim",
                  env={"JOURNAL_STREAM": f"{info.st_dev}:{info.st_ino}"}, stderr=stream.fileno())
    assert done.returncode == 0
    lines = log.read_text().splitlines()
    assert lines and all(line.startswith(("INFO ", "WARNING ", "ERROR ")) for line in lines), lines[:3]


def test_every_command_reads_the_consoles_environment(broker: int) -> None:
    env = {"GRIDCOURIER_MQTT": f"mqtt://127.0.0.1:{broker}", "GRIDCOURIER_ROBOT": "env-bot"}

    async def listen() -> bytes:
        async with aiomqtt.Client("127.0.0.1", broker) as client:
            await client.subscribe("gridcourier/env-bot/cmd", qos=1)
            sent = gc("cmd", "estop", "--timeout", "0.5", env=env)
            assert sent.returncode == 3, sent.stderr  # sent, and no robot answered
            assert json.loads(sent.stdout) == {"robot_id": "env-bot", "command": "estop", "sent": True,
                                               "answer": None}
            async for msg in client.messages:
                return bytes(msg.payload) if isinstance(msg.payload, (bytes, bytearray)) else b""
        return b""

    import asyncio

    assert json.loads(asyncio.run(asyncio.wait_for(listen(), 30)))["command"] == "estop"
    # a flag still wins over the variable
    flagged = gc("cmd", "stop", "--robot", "flag-bot", "--timeout", "0.5", env=env)
    assert json.loads(flagged.stdout)["robot_id"] == "flag-bot"


def test_exit_status_tells_bad_input_from_a_network_failure() -> None:
    missing = gc("cmd", "estop")
    assert missing.returncode == 2 and "GRIDCOURIER_MQTT" in missing.stderr
    with socket.socket() as s:  # bound, never listening: refused, and no other test's server can take it
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        down = gc("cmd", "estop", "--mqtt", f"mqtt://127.0.0.1:{port}")
    assert down.returncode == 3, down.stderr
    assert down.stderr.count("\n") == 1 and "Traceback" not in down.stderr
    assert gc("cmd", "estop", "--mqtt", "ftp://nowhere").returncode == 2


@given(st.text(max_size=40))
def test_settings_values_round_trip_through_toml_whatever_they_hold(value: str) -> None:
    assert tomllib.loads(f"v = {toml_string(value)}\n")["v"] == value


def test_a_saved_setting_with_a_newline_is_read_back(tmp_path: Path) -> None:
    path = tmp_path / "console.toml"
    save_settings(ConsoleSettings(key_file="/keys/odd\nname \"quoted\" \\ \t.key"), path)
    assert load_settings(path).key_file == "/keys/odd\nname \"quoted\" \\ \t.key"


def test_relative_xdg_directories_are_ignored(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv("GRIDCOURIER_CONSOLE_CONFIG", raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", "relative/config")
    assert config_path() == Path.home() / ".config" / "gridcourier" / "console.toml"
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path))
    assert config_path() == tmp_path / "gridcourier" / "console.toml"


def test_the_mqtt_links_reconnect_with_capped_doubling_backoff_and_jitter() -> None:
    """The loop both the robot's connections and the console's watcher use."""
    import asyncio
    import random

    from gridcourier.mqtt import Backoff, keep_connected

    delays: list[float] = []

    async def refused() -> None:
        raise aiomqtt.MqttError("connection refused")

    async def sleep(seconds: float) -> None:
        delays.append(seconds)
        if len(delays) == 8:
            raise asyncio.CancelledError

    async def go() -> None:
        with pytest.raises(asyncio.CancelledError):
            await keep_connected(refused, backoff=Backoff(initial_s=0.5, max_s=4.0, jitter=0.1),
                                 on_lost=lambda exc, wait: None, sleep=sleep, rng=random.Random(7))

    asyncio.run(go())
    bases = [0.5, 1.0, 2.0, 4.0, 4.0, 4.0, 4.0, 4.0]
    assert all(0.9 * b <= d <= 1.1 * b for d, b in zip(delays, bases, strict=True)), delays
    assert len({round(d / b, 6) for d, b in zip(delays, bases, strict=True)}) > 1  # jittered, not fixed


def test_with_several_brokers_the_waits_stay_short_while_the_others_take_over() -> None:
    """``failover_s``: after the first failure, and after a session that had stayed up ends, the
    waits stay at the first for that long (a cluster's nodes elect new leaders within seconds),
    then grow as usual. On a simulated clock: each attempt takes 2 s (a node that does not answer)."""
    import asyncio

    from gridcourier.mqtt import FAILOVER_WINDOW_S, Backoff, failover_window, keep_connected
    from gridcourier.mqtt_url import Brokers

    assert failover_window(Brokers.parse("mqtt://a,mqtt://b")) == FAILOVER_WINDOW_S
    assert failover_window(Brokers.parse("mqtt://a")) == 0.0
    now = [0.0]
    delays: list[float] = []
    lengths = iter([60.0] + [2.0] * 30)  # one long session, then attempts that time out

    async def session() -> None:
        now[0] += next(lengths)
        raise aiomqtt.MqttError("operation timed out")

    async def sleep(seconds: float) -> None:
        delays.append(seconds)
        now[0] += seconds
        if len(delays) == 16:
            raise asyncio.CancelledError

    async def go() -> None:
        with pytest.raises(asyncio.CancelledError):
            await keep_connected(session, backoff=Backoff(initial_s=0.5, max_s=8.0, jitter=0.0),
                                 on_lost=lambda exc, wait: None, sleep=sleep, clock=lambda: now[0],
                                 failover_s=10.0)

    asyncio.run(go())
    # the session of 60 s ends at 60: brisk until 70, five attempts of 2 s with waits of 0.5 s
    assert delays[:5] == [0.5] * 5 and delays[5:9] == [1.0, 2.0, 4.0, 8.0] and delays[9:] == [8.0] * 7


@pytest.mark.parametrize(("argv", "names"), [
    (["runtime"], ("mqtt", "robot", "jsonblob", "key_file")),
    (["publish", "plan.json"], ("mqtt", "robot", "jsonblob", "key_file")),
    (["cmd", "stop"], ("mqtt", "robot")),
    (["forget"], ("mqtt", "robot")),
    (["console"], ("mqtt", "robot", "jsonblob")),
    (["demo"], ("mqtt",)),
])
def test_each_command_takes_the_consoles_variables_and_a_flag_still_wins(
        argv: list[str], names: tuple[str, ...], monkeypatch: pytest.MonkeyPatch) -> None:
    from gridcourier.launch.main import ENV_OPTIONS, _from_environment, build_parser

    values = {"mqtt": "mqtt://env-host:1883", "robot": "env-bot", "jsonblob": "http://env/api/jsonBlob",
              "key_file": "/env/plan.key"}
    for name in ENV_OPTIONS:
        monkeypatch.setenv(ENV_OPTIONS[name], values[name])
    args = build_parser().parse_args(argv)
    _from_environment(args)
    for name in names:
        assert getattr(args, name) == values[name], name
    flagged = build_parser().parse_args([*argv, "--mqtt", "mqtt://flag-host:1883"])
    _from_environment(flagged)
    assert flagged.mqtt == "mqtt://flag-host:1883"


def test_the_console_logs_to_its_file_never_to_the_screen(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]) -> None:
    import logging

    from gridcourier.console.settings import log_to_file

    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path))
    root = logging.getLogger()
    saved = root.handlers[:], root.level
    try:
        path = log_to_file()
        logging.getLogger("gridcourier.test").warning("broker went away")
        for handler in root.handlers:
            handler.flush()
    finally:
        for handler in root.handlers:
            handler.close()
        root.handlers[:], root.level = saved
    assert path == tmp_path / "gridcourier" / "gridcourier.console.log"
    assert "broker went away" in path.read_text()
    assert "broker went away" not in capfd.readouterr().err
