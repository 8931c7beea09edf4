"""The one MQTT client factory and the one reconnect loop (the ground floor's only aiomqtt user).

The robot's link (:mod:`gridcourier.runtime.link.mqtt_link`) and the console's watcher
(:mod:`gridcourier.console.links`) both keep a connection up through broker restarts::

    connect --ok--> serve ... connection lost --> wait backoff (+-jitter) --> connect again
       |                                              ^
       +--refused / unreachable-----------------------+      backoff doubles up to max_s,
                                                             back to initial_s after a session
                                                             that stayed up stable_s or longer

Jitter keeps a fleet of robots that lost the same broker from reconnecting in lockstep.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import random
import ssl
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Coroutine
from dataclasses import dataclass
from typing import Any, NoReturn

import aiomqtt

from gridcourier.errors import ConfigError
from gridcourier.mqtt_url import SOCKET_OPTIONS, BrokerAddress, Brokers

log = logging.getLogger(__name__)

#: What a lost or refused connection raises.
MqttError = aiomqtt.MqttError


def client(address: BrokerAddress, tls: ssl.SSLContext | None = None, *,
           logger: logging.Logger | None = None, **options: Any) -> aiomqtt.Client:
    """An MQTT client for ``address``, Nagle off (see ``SOCKET_OPTIONS``), logging to ``logger``."""
    return aiomqtt.Client(address.host, address.port, socket_options=SOCKET_OPTIONS,
                          username=address.username, password=address.password, tls_context=tls,
                          logger=logger or log, **options)


#: With several brokers (the nodes of a cluster), how long one may take to answer (its CONNACK, a
#: SUBACK, a PUBACK) before the client leaves it for the next: a node whose cluster is electing new
#: leaders after another died takes connections and answers nothing for seconds (aiomqtt's own
#: default, 10 s, made a failover take 15). A caller's own ``timeout`` wins.
FAILOVER_TIMEOUT_S = 2.0
#: With several brokers, how long after a session is lost the client keeps retrying at its first
#: wait (:func:`keep_connected`): NATS elects a dead node's stream leaders again 4-9 s after it died.
FAILOVER_WINDOW_S = 30.0


@contextlib.asynccontextmanager
async def connection(address: BrokerAddress | Brokers, tls: ssl.SSLContext | None = None, *,
                     logger: logging.Logger | None = None, **options: Any) -> AsyncIterator[aiomqtt.Client]:
    """A connected client for the block; a cancel stays a cancel.

    Given several brokers (:class:`Brokers`), it connects to the one that took the last connection
    and, when that one refuses, cannot be reached or does not answer within
    :data:`FAILOVER_TIMEOUT_S`, to the next (failover); a session that fails on one makes the next
    attempt start with the one after it.

    aiomqtt can turn a cancel that lands mid-disconnect into an MqttError; a reconnect loop that
    retried on it would swallow the cancel and keep a stopped link alive.
    """
    brokers = address if isinstance(address, Brokers) else Brokers((address,))
    if len(brokers.addresses) > 1:
        options.setdefault("timeout", FAILOVER_TIMEOUT_S)
    candidates = brokers.order()
    for k, candidate in enumerate(candidates):
        entered = cancelled = False
        try:
            async with client(candidate, tls, logger=logger, **options) as connected:
                entered = True
                brokers.took(candidate)
                try:
                    yield connected
                except asyncio.CancelledError:
                    cancelled = True
                    raise
            return
        except aiomqtt.MqttError as exc:
            if cancelled:
                raise asyncio.CancelledError from None
            if entered:
                brokers.lost(candidate)
                raise
            if k == len(candidates) - 1:
                raise
            (logger or log).warning("MQTT broker %s: %s; trying %s", candidate, exc, candidates[k + 1])


def last_will(topic: str, payload: bytes) -> aiomqtt.Will:
    """What the broker publishes for a client whose connection dies (QoS 1, retained)."""
    return aiomqtt.Will(topic, payload, qos=1, retain=True)


def checkpoint() -> None:
    """Raise CancelledError if the current task has a cancel pending.

    :func:`publish` and :func:`subscribe` call it after each awaited aiomqtt call in a long-lived
    session: on Python
    3.11 ``asyncio.wait_for`` (which aiomqtt awaits its acknowledgements through) loses a cancel
    that lands as the acknowledgement arrives, and the task would carry on as if it had not been
    stopped. Not for cleanup that runs while a cancel is being handled (a goodbye), and not in a
    task that waits on a TaskGroup: 3.11 leaves such a task's cancel count raised when a child fails.
    """
    if _cancelling():
        raise asyncio.CancelledError


async def publish(client: aiomqtt.Client, topic: str, payload: bytes | str, **options: Any) -> None:
    """``client.publish`` in a long-lived session, then :func:`checkpoint` (a lost cancel raised)."""
    await client.publish(topic, payload, **options)
    checkpoint()


async def subscribe(client: aiomqtt.Client, topic: str, **options: Any) -> None:
    """``client.subscribe`` in a long-lived session, then :func:`checkpoint`."""
    await client.subscribe(topic, **options)
    checkpoint()


async def serve_both(receive: Coroutine[Any, Any, None], transmit: Coroutine[Any, Any, None], *,
                     goodbye: Callable[[], Awaitable[None]]) -> NoReturn:
    """Run a connection's receiving and transmitting loops until one fails (its error is raised);
    on a cancel (a clean exit), ``goodbye()`` runs before the cancel goes on, on the same connection.

    Two tasks awaited by hand, not a TaskGroup: on Python 3.11 a TaskGroup whose child fails while
    the parent waits in ``__aexit__`` leaves the parent's cancel count raised, and :func:`checkpoint`
    would then take the next connection for a cancelled one and stop the link.
    """
    tasks = (asyncio.create_task(receive), asyncio.create_task(transmit))
    try:
        done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_EXCEPTION)
    except asyncio.CancelledError:
        for task in tasks:
            task.cancel()
        await goodbye()
        raise
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
    for task in done:
        error = task.exception()
        if error is not None:
            raise error
    raise aiomqtt.MqttError("the connection's tasks ended")


def _cancelling() -> bool:
    """Whether the current task has a cancel pending (one aiomqtt may have turned into an error:
    while connecting, or while disconnecting)."""
    task = asyncio.current_task()
    return task is not None and task.cancelling() > 0


@dataclass(frozen=True, kw_only=True)
class Backoff:
    """How long to wait between reconnection attempts."""

    initial_s: float = 0.5
    """The first wait after a connection is lost or refused."""
    max_s: float = 30.0
    """The longest wait; each failure doubles the wait up to this."""
    jitter: float = 0.1
    """Each wait is scaled by a random factor in ``[1 - jitter, 1 + jitter]``."""
    stable_s: float = 10.0
    """A session that stayed up this long resets the wait to ``initial_s``."""

    def __post_init__(self) -> None:
        if not 0 < self.initial_s <= self.max_s:
            raise ConfigError(f"backoff needs 0 < initial_s <= max_s, got {self.initial_s}, {self.max_s}")
        if not 0 <= self.jitter < 1:
            raise ConfigError(f"backoff jitter must be in [0, 1), got {self.jitter}")


def failover_window(address: BrokerAddress | Brokers) -> float:
    """How long :func:`keep_connected` should retry briskly after losing a session to ``address``:
    :data:`FAILOVER_WINDOW_S` for the nodes of a cluster, nothing for one broker."""
    return FAILOVER_WINDOW_S if isinstance(address, Brokers) and len(address.addresses) > 1 else 0.0


async def keep_connected(session: Callable[[], Awaitable[None]], *, backoff: Backoff,
                         on_lost: Callable[[Exception, float], None],
                         sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
                         rng: random.Random | None = None,
                         clock: Callable[[], float] = time.monotonic, failover_s: float = 0.0) -> NoReturn:
    """Run ``session`` again each time it fails with an MqttError, until cancelled.

    ``on_lost(error, wait_s)`` is told of each failure before the wait. ``failover_s``: for this
    long after the first failure, and after one that ends a session that had stayed up, every
    wait is the first one (the other nodes of a cluster take the session over once they have
    elected new leaders, within seconds: a wait doubled four times over would miss that by as
    many); after it, the waits grow as usual.
    """
    rng = rng or random.Random()
    wait = backoff.initial_s
    brisk_until, brisked = -math.inf, False
    while True:
        checkpoint()
        began = clock()
        try:
            await session()
            error: Exception = aiomqtt.MqttError("session ended")
        except aiomqtt.MqttError as exc:
            if _cancelling():  # a stopped link must stop, never reconnect
                raise asyncio.CancelledError from None
            error = exc
        if clock() - began >= backoff.stable_s or not brisked:
            wait = backoff.initial_s
            brisk_until, brisked = clock() + failover_s, True
        delay = wait * rng.uniform(1 - backoff.jitter, 1 + backoff.jitter)
        on_lost(error, delay)
        await sleep(delay)
        if clock() >= brisk_until:
            wait = min(backoff.max_s, wait * 2)
