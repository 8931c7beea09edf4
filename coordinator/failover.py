"""Coordinators on several hosts, one serving at a time: a lease on the broker, a replicated state.

Every instance runs the same ``fleet serve --failover``. It starts as a standby: it listens to
the lease, to the checkpoints and to everything the robots and the task senders publish. When
the lease is free it claims it; the greater claim wins, and the winner takes up the newest
checkpoint, plays on top of it what it heard since (moves done, tasks, the robots' states:
taking in twice what the checkpoint had taken in already changes nothing), and serves::

    standby --lease free--> claim (term + 1) --settle: no greater claim--> active
       ^                      |                                              |
       +--a greater claim-----+----------------------------------------------+--a greater lease,
                                                                               or no renewal
                                                                               acknowledged for
                                                                               most of a lease

The lease is free when its holder's last will says it is ``lost`` (its connection died: the
broker tells at once), or when nothing was heard from it for a whole lease (its host froze or
was cut off: the broker would notice only after one and a half keep-alives). The holder sends
its checkpoint, and waits for the broker to acknowledge it, before the releases it covers, so
whoever takes over knows every move released: nothing is released twice, and a robot holds at
the end of what it was released while no coordinator is live. An active instance that has not
had a renewal acknowledged for three quarters of a lease stops before it releases anything (a
standby waits a whole lease from the last renewal it heard): two never release at once.

It needs clocks that run at the same rate, not clocks that agree (every time is measured by the
instance that uses it), and the hosts' clocks within a second of each other for the robots' own
check that a release is not older than the newest they took (NTP does both).
"""

from __future__ import annotations

import collections
import logging
import math
import socket
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from gridcourier.errors import FleetError, PlanError
from gridcourier.mqtt import MqttError
from gridcourier.protocol import Checkpoint, Lease, check_robot_id, fleet_topic, utc_now_iso
from gridcourier.signing import sign, verify

log = logging.getLogger(__name__)

#: How long a lease lasts without a renewal (the holder renews it four times as often).
LEASE_S = 3.0
#: The holder renews its lease this often, as a share of it.
RENEW_SHARE = 0.25
#: A claim waits this share of a lease for a greater one before it serves.
SETTLE_SHARE = 0.1
#: The holder stops releasing when its newest acknowledged renewal is this share of a lease old.
FENCE_SHARE = 0.75
#: What a standby keeps of the robots' events and tasks from before the newest checkpoint it has
#: (a message the holder took in just after it wrote one reaches a standby just before it).
REPLAY_MARGIN_S = 10.0
#: The most events and tasks a standby keeps to play again.
MAX_TAIL = 200_000
#: The most robots' retained states and availabilities a standby keeps.
MAX_LATEST = 20_000


class SteppedDown(MqttError):
    """The session ends: another instance holds the lease, or this one could not renew it."""


def default_instance() -> str:
    """A name for this instance: the host's, and a few random characters (a restart is another)."""
    host = "".join(c for c in socket.gethostname() if c.isalnum() or c in "-_")[:40] or "host"
    return f"{host}-{uuid.uuid4().hex[:6]}"


@dataclass(frozen=True, kw_only=True)
class FailoverConfig:
    """How an instance takes part in failover."""

    instance: str
    """Its name in the lease (unique among the fleet's coordinators)."""
    lease_s: float = LEASE_S

    def __post_init__(self) -> None:
        try:
            check_robot_id(self.instance)
        except PlanError as exc:
            raise FleetError(f"--instance: {exc}") from None
        if not 0.2 <= self.lease_s <= 600 or math.isnan(self.lease_s):
            raise FleetError(f"the lease must be 0.2 to 600 seconds, got {self.lease_s}")


class Failover:
    """One instance's view of the lease, and what it keeps while it stands by."""

    def __init__(self, fleet: str, config: FailoverConfig, key: bytes | None, *,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self.me = config.instance
        self.key = key
        self.clock = clock
        self.lease_topic = fleet_topic(fleet, "lease")
        self.checkpoint_topic = fleet_topic(fleet, "checkpoint")
        self.active = False
        self.term = 0
        """this instance's term while it holds the lease"""
        self.renewed_at = -math.inf
        """when the newest renewal that the broker acknowledged was sent"""
        self.seq = 0
        self.holder: Lease | None = None
        """the live lease heard last (None: none heard, or its holder is lost)"""
        self.heard_at = -math.inf
        self.max_term = 0
        self.checkpoint: Checkpoint | None = None
        self.checkpoint_at = -math.inf
        self.latest: dict[str, bytes] = {}
        self.tail: collections.deque[tuple[float, str, bytes]] = collections.deque(maxlen=MAX_TAIL)
        self.refused = 0
        self.began = clock()

    # -- messages in

    def _checked(self, document: Any) -> Any:
        if self.key is not None:
            verify(document, self.key)
        return document

    def take(self, name: str, payload: bytes) -> bool:
        """A message on the lease or checkpoint topic (False: another topic); a bad one is refused
        in a log line. SteppedDown when this instance is active and another outranks it."""
        if name == self.lease_topic:
            if payload:
                self._guarded(lambda: self._lease(self._checked(Lease.from_json(payload))))
            return True
        if name == self.checkpoint_topic:
            if payload:
                self._guarded(lambda: self._checkpoint(self._checked(Checkpoint.from_json(payload))))
            return True
        return False

    def _guarded(self, take: Callable[[], None]) -> None:
        try:
            take()
        except PlanError as exc:
            self.refused += 1
            log.warning("failover: refused a message: %s", exc)

    def _lease(self, lease: Lease) -> None:
        self.max_term = max(self.max_term, lease.term)
        if self.active:
            if lease.holder != self.me and lease.state == "active" and lease.rank > (self.term, self.me):
                raise SteppedDown(f"instance {lease.holder!r:.40} holds the lease in term {lease.term}")
            return
        current = self.holder
        if lease.state == "lost":
            if current is not None and lease.holder == current.holder:
                log.info("failover: %s is lost; the lease is free", current.holder)
                self.holder = None
            return
        expired = self.clock() - self.heard_at >= self.config.lease_s
        if current is None or lease.rank >= current.rank or expired:
            self.holder, self.heard_at = lease, self.clock()

    def _checkpoint(self, checkpoint: Checkpoint) -> None:
        self.max_term = max(self.max_term, checkpoint.term)
        if self.active:
            if checkpoint.holder != self.me and checkpoint.term > self.term:
                raise SteppedDown(f"instance {checkpoint.holder!r:.40} checkpoints in term {checkpoint.term}")
            return
        if self.checkpoint is None or checkpoint.rank > self.checkpoint.rank:
            self.checkpoint, self.checkpoint_at = checkpoint, self.clock()
            horizon = self.checkpoint_at - REPLAY_MARGIN_S
            while self.tail and self.tail[0][0] < horizon:
                self.tail.popleft()

    def keep(self, name: str, payload: bytes, *, latest: bool) -> None:
        """Keep a robot's or task sender's message to play on the checkpoint at a takeover:
        ``latest``, a retained state (only the newest counts), or else an event or a task."""
        if latest:
            if name in self.latest or len(self.latest) < MAX_LATEST:
                self.latest[name] = payload
            return
        if len(self.tail) == self.tail.maxlen:
            log.warning("failover: more than %d messages since the newest checkpoint; the oldest "
                        "is dropped (the robots' retained states tell their moves again)", MAX_TAIL)
        self.tail.append((self.clock(), name, payload))

    # -- the lease

    def free_in(self) -> float:
        """Seconds until a standby may claim the lease (0: now)."""
        now = self.clock()
        if self.holder is None:  # none live heard: wait a whole lease from the start for one
            return max(0.0, self.began + self.config.lease_s - now) if self.heard_at == -math.inf else 0.0
        return max(0.0, self.heard_at + self.config.lease_s - now)

    def claim(self) -> str:
        """A claim of the next term (to publish, retained); :meth:`won` says after the settle."""
        self.term = self.max_term + 1
        self.holder, self.heard_at = None, -math.inf
        log.info("failover: %s claims the lease, term %d", self.me, self.term)
        return self.lease().to_json()

    def won(self) -> bool:
        """After the settle: whether this instance's claim stands (it heard its own, and none greater)."""
        held = self.holder
        if held is None or held.holder != self.me or held.term != self.term:
            return False
        self.active, self.seq = True, 0
        return True

    @property
    def settle_s(self) -> float:
        return SETTLE_SHARE * self.config.lease_s

    def lease(self) -> Lease:
        """This instance's lease now (to renew it)."""
        lease = Lease(holder=self.me, term=self.term, created_at=utc_now_iso())
        return sign(lease, self.key) if self.key is not None else lease

    def will(self) -> bytes:
        """This instance's last will: it is lost."""
        lost = Lease(holder=self.me, state="lost", created_at=utc_now_iso())
        return (sign(lost, self.key) if self.key is not None else lost).to_json().encode()

    def renewed(self, sent_at: float) -> None:
        """The broker acknowledged a renewal sent at ``sent_at``."""
        self.renewed_at = max(self.renewed_at, sent_at)

    def fence(self) -> None:
        """SteppedDown unless the lease is surely still this instance's: checked before anything
        is released."""
        if self.clock() - self.renewed_at >= FENCE_SHARE * self.config.lease_s:
            age = self.clock() - self.renewed_at
            raise SteppedDown(f"no renewal of the lease acknowledged for {age:.1f} s")

    def checkpoint_of(self, state: dict[str, Any]) -> str:
        """The next checkpoint of this instance's state (to publish, retained, before releasing)."""
        self.seq += 1
        checkpoint = Checkpoint(holder=self.me, term=self.term, seq=self.seq, state=state,
                                created_at=utc_now_iso())
        return (sign(checkpoint, self.key) if self.key is not None else checkpoint).to_json()

    def replay(self) -> list[tuple[str, bytes]]:
        """At a takeover: what to take in on top of the checkpoint, oldest first (events and
        tasks, then every robot's newest state), forgotten here."""
        out = [(name, payload) for _, name, payload in self.tail] + list(self.latest.items())
        self.tail.clear()
        self.latest.clear()
        return out

    def stand_by(self) -> None:
        """Back to standing by, at a new session (the newest checkpoint known is kept)."""
        self.active = False
        self.holder, self.heard_at, self.began = None, -math.inf, self.clock()

