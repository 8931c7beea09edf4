"""The operator side's network links (the console's only aiomqtt and httpx user).

Plans go out; robot telemetry, state, availability and events come in (:class:`RobotWatcher`).

Over MQTT a plan goes to ``gridcourier/<robot>/plan``, retained with QoS 1, so a robot that
connects later still gets it. To a jsonblob-style server it is POSTed to the collection URL
(``.../api/jsonBlob``: the answer's ``Location`` is the blob URL) or PUT to a blob URL.
"""

from __future__ import annotations

import asyncio
import logging
import uuid
from collections.abc import Callable
from typing import Any

import aiomqtt
import httpx

from gridcourier.errors import NetworkError, PlanError
from gridcourier.grid import Direction
from gridcourier.jobs import Job
from gridcourier.mqtt import Backoff, connection, failover_window, keep_connected, subscribe
from gridcourier.mqtt_url import Brokers
from gridcourier.protocol import (
    MAX_MESSAGE_BYTES,
    Command,
    FleetState,
    FleetTask,
    Plan,
    RobotEvent,
    RobotReport,
    RobotState,
    check_robot_id,
    fleet_topic,
    parse_robot_message,
    topic,
)
from gridcourier.untrusted import load_json

log = logging.getLogger(__name__)


class PublishError(NetworkError):
    """A plan could not be published; the message says where and why."""


async def _publish_once(url: str, robot_id: str, name: str, payload: str, *, retain: bool,
                        what: str, timeout_s: float, ca_file: str | None) -> Brokers:
    """Connect, publish one QoS 1 message on the robot's topic ``name``, disconnect."""
    address = Brokers.parse(url)
    try:
        async with connection(address, address.tls_context(ca_file), logger=log, timeout=timeout_s) as client:
            await client.publish(topic(robot_id, name), payload, qos=1, retain=retain, timeout=timeout_s)
    except aiomqtt.MqttError as exc:
        raise PublishError(f"cannot {what} {address}: {exc}") from exc
    return address


async def publish_mqtt(plan: Plan, url: str, robot_id: str, *, timeout_s: float = 5.0,
                       ca_file: str | None = None) -> None:
    """Publish ``plan`` as the robot's retained plan (``ca_file``: the broker's CA for mqtts)."""
    address = await _publish_once(url, robot_id, "plan", plan.to_json(), retain=True, what="publish to",
                                  timeout_s=timeout_s, ca_file=ca_file)
    log.info("plan %s published to %s for %s", plan.plan_id, address, robot_id)


async def publish_job(job: Job, url: str, robot_id: str, *, timeout_s: float = 5.0,
                      ca_file: str | None = None) -> None:
    """Publish ``job`` as the robot's retained job."""
    address = await _publish_once(url, robot_id, "job", job.to_json(), retain=True, what="publish to",
                                  timeout_s=timeout_s, ca_file=ca_file)
    log.info("job %s published to %s for %s", job.job_id, address, robot_id)


#: Seconds ``cmd`` waits for the robot's answer by default.
ANSWER_TIMEOUT_S = 5.0


async def send_command(url: str, robot_id: str, name: str, *, timeout_s: float = ANSWER_TIMEOUT_S,
                       ca_file: str | None = None, job_id: str | None = None,
                       stop: int | None = None, at: str | None = None, heading: Direction | None = None,
                       radius_m: float | None = None) -> RobotEvent | None:
    """Send ``name`` (stop, resume, estop, confirm, cancel, relocate) to ``robot_id`` (QoS 1, never
    retained) and wait for its answer: ``command_accepted`` or ``command_rejected`` carrying the
    command's id, or None when none came within ``timeout_s``. ``job_id`` and ``stop`` say which
    job and stop a confirm or cancel is meant for. A ``relocate`` (``at``, ``heading``,
    ``radius_m``) is followed to its end: ``relocated``, or ``lost`` with why (its scan and
    search take seconds)."""
    command = Command(command=name, id=uuid.uuid4().hex, job_id=job_id, stop=stop, at=at, heading=heading,
                      radius_m=radius_m)
    ends = ("command_rejected", "relocated", "lost") if name == "relocate" else \
        ("command_accepted", "command_rejected")

    async def send() -> None:
        await _publish_once(url, robot_id, "cmd", command.to_json(), retain=False,
                            what=f"send {name} through", timeout_s=timeout_s, ca_file=ca_file)

    try:
        return await watch_events(url, robot_id, lambda e: e.command_id == command.id, ends, lambda e: None,
                                  ready=send, timeout_s=timeout_s, ca_file=ca_file)
    except NoAnswer:
        return None


async def robot_state(url: str, robot_id: str, *, timeout_s: float = 2.0,
                      ca_file: str | None = None) -> RobotState | None:
    """The robot's retained state, None when the broker holds none (or it is unreadable)."""
    address = Brokers.parse(url)
    try:
        async with connection(address, address.tls_context(ca_file), logger=log, timeout=timeout_s) as client:
            await subscribe(client, topic(robot_id, "state"), qos=1)
            async with asyncio.timeout(timeout_s):
                async for msg in client.messages:
                    payload = msg.payload if isinstance(msg.payload, bytes) else str(msg.payload).encode()
                    if not payload:
                        return None
                    report = parse_robot_message("state", payload)
                    return report if isinstance(report, RobotState) else None
    except TimeoutError:
        return None
    except PlanError as exc:
        log.warning("robot %s's retained state is unreadable: %s", robot_id, exc)
        return None
    except aiomqtt.MqttError as exc:
        raise PublishError(f"cannot read the state of {robot_id} from {address}: {exc}") from exc
    return None


#: Events that end a job, as ``follow_job`` waits for them.
JOB_ENDS = ("job_done", "job_cancelled", "job_rejected")


class NoAnswer(PublishError):
    """The robot said nothing that ends the wait within the time given."""


async def watch_events(url: str, robot_id: str, mine: Callable[[RobotEvent], bool], ends: tuple[str, ...],
                       on_event: Callable[[RobotEvent], None], *, ready: Callable[[], Any] | None = None,
                       timeout_s: float, ca_file: str | None = None) -> RobotEvent:
    """Hand each of the robot's events that ``mine`` picks to ``on_event`` until one named in
    ``ends`` comes; return it. ``ready`` is awaited once the events are subscribed (so none is
    missed: it sends what they answer). NoAnswer after ``timeout_s``."""
    address = Brokers.parse(url)
    reached = False
    try:
        async with connection(address, address.tls_context(ca_file), logger=log, timeout=10) as client:
            reached = True
            await subscribe(client, topic(robot_id, "event"), qos=1)
            if ready is not None:
                await ready()
            async with asyncio.timeout(timeout_s):
                async for msg in client.messages:
                    payload = msg.payload if isinstance(msg.payload, bytes) else str(msg.payload).encode()
                    try:
                        report = parse_robot_message("event", payload)
                    except PlanError as exc:
                        log.warning("unreadable event from %s: %s", robot_id, exc)
                        continue
                    if not isinstance(report, RobotEvent) or not mine(report):
                        continue
                    on_event(report)
                    if report.event in ends:
                        return report
    except TimeoutError:
        raise NoAnswer(f"{robot_id} did not answer within {timeout_s:g} s") from None
    except aiomqtt.MqttError as exc:
        if not reached:
            raise PublishError(f"cannot reach {address}: {exc}") from exc
        raise PublishError(f"lost {address} while waiting for {robot_id}: {exc}") from exc
    raise PublishError(f"lost {address} while waiting for {robot_id}")


async def follow_job(url: str, robot_id: str, job_id: str, on_event: Callable[[RobotEvent], None], *,
                     ready: Callable[[], Any] | None = None, timeout_s: float = 3600.0,
                     ca_file: str | None = None, ends: tuple[str, ...] = JOB_ENDS) -> RobotEvent:
    """Hand every event of job ``job_id`` (its legs' too) to ``on_event`` until one of ``ends``;
    return it (NoAnswer after ``timeout_s``). ``ready`` is awaited once the events are subscribed."""
    def mine(report: RobotEvent) -> bool:
        return report.job_id == job_id or (report.plan_id or "").startswith(job_id + "/")

    try:
        return await watch_events(url, robot_id, mine, ends, on_event, ready=ready, timeout_s=timeout_s,
                                  ca_file=ca_file)
    except NoAnswer:
        raise NoAnswer(f"job {job_id} did not end within {timeout_s:g} s" if ends == JOB_ENDS else
                       f"{robot_id} did not answer job {job_id} within {timeout_s:g} s") from None


async def fleet_task(url: str, fleet: str, task: FleetTask, ends: tuple[str, ...], *,
                     timeout_s: float = 5.0, ca_file: str | None = None,
                     on_event: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any] | None:
    """Give ``task`` to fleet coordinator ``fleet`` and return its first event about it that is
    one of ``ends`` (``task_queued``, ``task_done``, ``task_rejected``); None after ``timeout_s``.
    ``on_event`` hears every event about it until then."""
    address = Brokers.parse(url)
    events = fleet_topic(fleet, "events")
    try:
        async with connection(address, address.tls_context(ca_file), logger=log, timeout=timeout_s) as client:
            await client.subscribe(events, qos=1)
            await client.publish(fleet_topic(fleet, "tasks"), task.to_json(), qos=1)
            async with asyncio.timeout(timeout_s):
                async for msg in client.messages:
                    if str(msg.topic) != events or not isinstance(msg.payload, bytes):
                        continue
                    try:
                        event = load_json(msg.payload, "fleet event", max_bytes=MAX_MESSAGE_BYTES,
                                          max_depth=4)
                    except PlanError:
                        continue  # not ours to show; a bad one is not an answer
                    if not isinstance(event, dict) or event.get("id") != task.id:
                        continue
                    if on_event is not None:
                        on_event(event)
                    if event.get("event") in ends:
                        return event
    except TimeoutError:
        return None
    except aiomqtt.MqttError as exc:
        raise PublishError(f"cannot reach the broker at {address}: {exc}") from exc
    return None


async def watch_fleet(url: str, fleet: str, on_state: Callable[[FleetState], None],
                      on_link: OnLinkChange, *, ca_file: str | None = None,
                      backoff: Backoff | None = None) -> None:
    """Hand every state fleet coordinator ``fleet`` publishes to ``on_state``, through broker
    restarts, until cancelled; a malformed one is logged and skipped."""
    address = Brokers.parse(url)
    tls = address.tls_context(ca_file)
    name = fleet_topic(fleet, "state")

    async def session() -> None:
        async with connection(address, tls, logger=log, keepalive=10) as client:
            await subscribe(client, name, qos=1)
            on_link(True, str(address))
            async for msg in client.messages:
                if str(msg.topic) != name or not isinstance(msg.payload, bytes) or not msg.payload:
                    continue
                try:
                    on_state(FleetState.from_json(msg.payload))
                except PlanError as exc:
                    log.warning("dropped a fleet state: %s", exc)

    def lost(exc: Exception, wait_s: float) -> None:
        on_link(False, f"{address}: {exc}")

    await keep_connected(session, backoff=backoff or Backoff(initial_s=0.25, max_s=5.0), on_lost=lost,
                         failover_s=failover_window(address))


async def clear_retained(url: str, topics: list[str], *, timeout_s: float = 5.0,
                         ca_file: str | None = None) -> None:
    """Publish an empty retained message (which deletes the retained one) on each of ``topics``."""
    address = Brokers.parse(url)
    try:
        async with connection(address, address.tls_context(ca_file), logger=log, timeout=timeout_s) as client:
            for name in topics:
                await client.publish(name, b"", qos=1, retain=True, timeout=timeout_s)
    except aiomqtt.MqttError as exc:
        raise PublishError(f"cannot clear retained topics on {address}: {exc}") from exc


async def publish_blob(plan: Plan, url: str, *, token: str | None = None,
                       timeout_s: float = 10.0) -> str:
    """POST (to a collection URL) or PUT (to a blob URL) ``plan``; return the blob's URL."""
    headers = {"Content-Type": "application/json", "Accept": "application/json"}
    if token:
        headers["Authorization"] = f"Bearer {token}"
    collection = url.rstrip("/").endswith("/api/jsonBlob")
    try:
        async with httpx.AsyncClient(follow_redirects=True, timeout=timeout_s) as http:
            if collection:
                response = await http.post(url, content=plan.to_json(), headers=headers)
            else:
                response = await http.put(url, content=plan.to_json(), headers=headers)
    except httpx.HTTPError as exc:
        raise PublishError(f"cannot reach {url}: {exc or type(exc).__name__}") from exc
    expected = 201 if collection else 200
    if response.status_code != expected:
        detail = response.text[:120].strip().replace("\n", " ")
        raise PublishError(f"{url} answered HTTP {response.status_code}: {detail}")
    location = response.headers.get("Location", url) if collection else url
    log.info("plan %s published to %s", plan.plan_id, location)
    return location


#: Robot topics the console listens to, for every robot on the broker.
WATCHED_TOPICS = ("telemetry", "state", "availability", "event")

#: Signature of the sink for robot messages: (robot id, topic name, typed message).
OnRobotMessage = Callable[[str, str, RobotReport], None]
#: Signature of the sink for link changes: (connected, detail).
OnLinkChange = Callable[[bool, str], None]


class RobotWatcher:
    """Watches every robot on a broker and sends them commands; ``run()`` until cancelled.

    Reconnects with capped backoff, so the console survives the broker going away; each change
    of the link is reported through ``on_link``.
    """

    def __init__(self, url: str, on_message: OnRobotMessage, on_link: OnLinkChange, *,
                 backoff: Backoff | None = None, ca_file: str | None = None) -> None:
        self.address = Brokers.parse(url)
        self.tls = self.address.tls_context(ca_file)
        self.on_message = on_message
        self.on_link = on_link
        self.backoff = backoff or Backoff(initial_s=0.25, max_s=5.0)
        self._client: aiomqtt.Client | None = None
        self.dropped = 0
        """Robot messages dropped as malformed."""

    @property
    def connected(self) -> bool:
        """Whether the broker is connected now."""
        return self._client is not None

    async def run(self) -> None:
        """Connect, listen and reconnect with backoff and jitter, until cancelled."""

        def lost(exc: Exception, wait_s: float) -> None:
            self._client = None
            self.on_link(False, f"{self.address}: {exc}")

        await keep_connected(self._session, backoff=self.backoff, on_lost=lost,
                             failover_s=failover_window(self.address))

    async def _session(self) -> None:
        async with connection(self.address, self.tls, logger=log, keepalive=10) as client:
            try:
                await self._listen(client)
            finally:
                self._client = None

    async def _listen(self, client: aiomqtt.Client) -> None:
        for name in WATCHED_TOPICS:
            await subscribe(client, f"gridcourier/+/{name}", qos=1 if name != "telemetry" else 0)
        self._client = client
        self.on_link(True, str(self.address))
        async for msg in client.messages:
            parts = str(msg.topic).split("/")
            if len(parts) != 3 or parts[2] not in WATCHED_TOPICS:
                continue
            payload = msg.payload if isinstance(msg.payload, bytes) else str(msg.payload).encode()
            try:
                robot_id = check_robot_id(parts[1])
                data = parse_robot_message(parts[2], payload)
                self.on_message(robot_id, parts[2], data)
            except PlanError as exc:  # a bad message is dropped and counted, never fatal
                self.dropped += 1
                log.warning("dropped a message on %r: %s", str(msg.topic)[:100], exc)
            except Exception:  # the watcher must outlive any one message, whatever it holds
                self.dropped += 1
                log.exception("dropped a message on %r", str(msg.topic)[:100])

    async def command(self, robot_id: str, name: str, *, job_id: str | None = None,
                      stop: int | None = None) -> None:
        """Send ``name`` (stop, resume, estop; confirm or cancel of ``job_id``, at ``stop``) to
        ``robot_id``; PublishError if not connected."""
        client = self._client
        if client is None:
            raise PublishError(f"cannot send {name}: not connected to {self.address}")
        command = Command(command=name, id=uuid.uuid4().hex, job_id=job_id, stop=stop)
        try:
            await client.publish(topic(robot_id, "cmd"), command.to_json(), qos=1, retain=False)
        except aiomqtt.MqttError as exc:
            raise PublishError(f"cannot send {name} to {robot_id}: {exc}") from exc

    async def publish_plan(self, plan: Plan, robot_id: str) -> None:
        """Publish ``plan`` as ``robot_id``'s retained plan on the watcher's own connection."""
        client = self._client
        if client is None:
            raise PublishError(f"cannot publish: not connected to {self.address}")
        try:
            await client.publish(topic(robot_id, "plan"), plan.to_json(), qos=1, retain=True)
        except aiomqtt.MqttError as exc:
            raise PublishError(f"cannot publish to {self.address}: {exc}") from exc
