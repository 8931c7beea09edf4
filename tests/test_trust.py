"""Trust: signed plans, replay rejection, authenticated TLS links, secrets kept out of logs."""

from __future__ import annotations

import asyncio
import json
import logging
import subprocess
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import aiomqtt
import pytest
from mosquitto import Broker
from robots import has_event, make_linked, make_robot, run_until_arrived, running
from waiting import until

from gridcourier.console.links import publish_mqtt
from gridcourier.errors import ConfigError, PlanError
from gridcourier.grid import Course, Direction
from gridcourier.protocol import Plan
from gridcourier.runtime.service import RobotService
from gridcourier.signing import canonical, load_key, sign, verify

pytestmark = pytest.mark.reliability

KEY = b"0123456789abcdef-test-key"
COURSE = Course(rows=2, cols=3, source=(0, 0), destination=(0, 2))


def plan(**changes: object) -> Plan:
    base = Plan(directions=(Direction.RIGHT, Direction.RIGHT), plan_id="p1", course=COURSE,
                start=(0, 0), created_at="2026-12-13T10:00:00.000Z")
    return replace(base, **changes)  # type: ignore[arg-type]


def keyed_robot(tmp_path: Path) -> RobotService:
    key = tmp_path / "plan.key"
    key.write_bytes(KEY + b"\n")
    key.chmod(0o600)
    service, _ = make_robot(plan_key_file=str(key))
    return service


def reasons(service: RobotService) -> list[str]:
    return [e["reason"] for e in service.events if e["event"] == "plan_rejected"]


def test_signature_round_trips_and_catches_changes() -> None:
    signed = sign(plan(), KEY)
    verify(signed, KEY)
    again = Plan.from_json(json.dumps(json.loads(signed.to_json()), indent=2, sort_keys=True))
    verify(again, KEY)  # spacing and key order do not matter
    with pytest.raises(PlanError, match="does not match"):
        verify(replace(signed, directions=(Direction.RIGHT,)), KEY)
    with pytest.raises(PlanError, match="does not match"):
        verify(signed, b"another-key-of-16-bytes")
    with pytest.raises(PlanError, match="not signed"):
        verify(plan(), KEY)
    assert b'"signature"' not in canonical(signed)


def test_key_files_are_checked(tmp_path: Path) -> None:
    short = tmp_path / "short.key"
    short.write_text("abc")
    short.chmod(0o600)
    with pytest.raises(ConfigError, match="at least 16"):
        load_key(short)
    with pytest.raises(ConfigError, match="does not exist"):
        load_key(tmp_path / "none.key")


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660])
def test_a_key_others_can_read_is_refused_naming_the_fix(tmp_path: Path, mode: int) -> None:
    key = tmp_path / "plan.key"
    key.write_bytes(KEY)
    key.chmod(mode)
    with pytest.raises(ConfigError, match=f"can be read by others \\(mode {mode:o}\\); make it private: "
                                          f"chmod 600 {key}") as caught:
        load_key(key)
    assert "\n" not in str(caught.value)
    key.chmod(0o600)
    assert load_key(key) == KEY
    key.chmod(0o400)
    assert load_key(key) == KEY


async def test_keyed_robot_rejects_unsigned_tampered_and_replayed_plans(tmp_path: Path) -> None:
    robot = keyed_robot(tmp_path)
    assert robot.status().signed_plans is True
    assert not robot.submit_plan(plan(), "mqtt")                               # unsigned
    tampered = replace(sign(plan(), KEY), directions=(Direction.RIGHT,))
    assert not robot.submit_plan(tampered, "mqtt")                             # changed after signing
    assert robot.submit_plan(sign(plan(revision=2), KEY), "mqtt")              # good
    assert not robot.submit_plan(sign(plan(revision=1), KEY), "mqtt")          # older revision
    older = sign(plan(plan_id="p0", created_at="2026-12-13T09:00:00.000Z"), KEY)
    assert not robot.submit_plan(older, "mqtt")                                # an older plan
    newer = sign(plan(plan_id="p3", created_at="2026-12-13T11:00:00.000Z"), KEY)
    assert robot.submit_plan(newer, "mqtt")
    got = reasons(robot)
    assert "not signed" in got[0] and "does not match" in got[1]
    assert "revision 1 is older than revision 2" in got[2] and "before the current plan" in got[3]


async def test_unkeyed_robot_takes_the_papers_bare_array_and_says_so() -> None:
    robot, _ = make_robot()
    assert robot.status().signed_plans is False
    robot.submit_document({"array": ["2", "2"]}, "jsonblob")
    async with running([(robot, [])]):
        await until(lambda: has_event(robot, "plan_accepted", "plan_rejected"), 10, "the plan to be checked")
    assert has_event(robot, "plan_accepted")


def test_signed_plan_published_with_the_cli_is_driven(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    from gridcourier.launch.main import main

    key = tmp_path / "plan.key"
    key.write_bytes(KEY)
    key.chmod(0o600)
    plan_file = tmp_path / "plan.json"
    plan_file.write_text(json.dumps({"array": ["2", "2"], "plan_id": "cli-1"}))
    broker = Broker(tmp_path, persistent=False)
    broker.start()
    try:
        assert main(["publish", str(plan_file), "--mqtt", broker.url, "--key-file", str(key)]) == 0
        assert json.loads(capsys.readouterr().out)["signed"] is True

        async def go() -> RobotService:
            service, extra = make_robot(mqtt_url=broker.url, plan_key_file=str(key),
                                        state_file=str(tmp_path / "state.json"))  # takes the retained plan
            await run_until_arrived([(service, extra)])
            return service

        assert asyncio.run(go()).cell == (0, 2)
    finally:
        broker.stop()


@pytest.fixture
def tls_broker(tmp_path: Path) -> Iterator[tuple[Broker, Path]]:
    """mosquitto with a certificate from a CA made here, and a password file; no anonymous login."""
    def run(*args: str) -> None:
        subprocess.run(args, check=True, capture_output=True, cwd=tmp_path)

    run("openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.crt",
        "-days", "1", "-subj", "/CN=gridcourier-test-ca")
    run("openssl", "req", "-newkey", "rsa:2048", "-nodes", "-keyout", "server.key", "-out", "server.csr",
        "-subj", "/CN=127.0.0.1")
    (tmp_path / "san.ext").write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    run("openssl", "x509", "-req", "-in", "server.csr", "-CA", "ca.crt", "-CAkey", "ca.key",
        "-CAcreateserial", "-out", "server.crt", "-days", "1", "-extfile", "san.ext")
    run("mosquitto_passwd", "-b", "-c", "passwd", "courier", "s3cret-pw")
    broker = Broker(tmp_path, persistent=False, extra=(
        f"cafile {tmp_path}/ca.crt\ncertfile {tmp_path}/server.crt\nkeyfile {tmp_path}/server.key\n"
        f"password_file {tmp_path}/passwd\n"))
    broker.conf.write_text(broker.conf.read_text().replace("allow_anonymous true", "allow_anonymous false"))
    broker.start()
    try:
        yield broker, tmp_path / "ca.crt"
    finally:
        broker.stop()


def test_tls_and_password_login_and_secrets_stay_out_of_logs(
        tls_broker: tuple[Broker, Path], caplog: pytest.LogCaptureFixture) -> None:
    broker, ca = tls_broker
    good = f"mqtts://courier:s3cret-pw@127.0.0.1:{broker.port}"
    bad = f"mqtts://courier:wrong-pw@127.0.0.1:{broker.port}"
    caplog.set_level(logging.DEBUG)

    async def go() -> tuple[RobotService, bool, str]:
        # the wrong password never gets in; the right one does, over TLS, and drives a plan
        linked = make_linked("intruder", bad, mqtt_ca_file=str(ca))
        intruder, link = linked.service, linked.link
        assert link is not None
        intruder_task = asyncio.create_task(intruder.run(linked.tasks))
        await until(lambda: link.failures >= 2, 20, "the broker to refuse the wrong password twice")
        kept_out = not link.connected and not link.subscribed.is_set()
        await publish_mqtt(Plan(directions=(Direction.RIGHT,), plan_id="tls-1"), good, "courier-1",
                           ca_file=str(ca))
        # the plan was retained before the robot came: it takes it with a state file
        robot, extra = make_robot("courier-1", mqtt_url=good, mqtt_ca_file=str(ca),
                                  state_file=str(ca.parent / "state.json"))
        await run_until_arrived([(robot, extra)])
        intruder_task.cancel()
        await asyncio.gather(intruder_task, return_exceptions=True)
        # anonymous and plain-text logins are refused
        refused = False
        try:
            async with aiomqtt.Client("127.0.0.1", broker.port, timeout=3):
                pass
        except aiomqtt.MqttError:
            refused = True
        reports = robot.status().to_json() + robot.telemetry().to_json() + json.dumps(list(robot.events))
        return robot, refused and kept_out, reports

    robot, refused, reports = asyncio.run(go())
    assert robot.cell == (0, 1) and refused
    seen = "\n".join(r.getMessage() for r in caplog.records) + reports
    assert "s3cret-pw" not in seen and "wrong-pw" not in seen
    assert "mqtts://courier@127.0.0.1" in seen  # the address is logged, without its password
    assert "not authori" in seen.lower()        # why the intruder was kept out


async def test_key_never_appears_in_logs_status_or_events(tmp_path: Path,
                                                          caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.DEBUG)
    robot = keyed_robot(tmp_path)
    robot.submit_plan(sign(plan(), KEY), "mqtt")
    robot.submit_plan(plan(plan_id="x"), "mqtt")
    seen = "\n".join(r.getMessage() for r in caplog.records) + json.dumps(list(robot.events))
    seen += robot.status().to_json()
    assert KEY.decode() not in seen
