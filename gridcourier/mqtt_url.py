"""Broker URLs, ``mqtt://[user:password@]host[:port]`` or ``mqtts://...`` (stdlib only)."""

from __future__ import annotations

import socket
import ssl
from dataclasses import dataclass, replace
from urllib.parse import unquote, urlsplit

from gridcourier.errors import ConfigError

#: Socket options for every MQTT client here: paho leaves Nagle's algorithm on, which holds a small
#: command (an e-stop) behind the previous unacknowledged packet for a delayed-ACK time (~40 ms).
SOCKET_OPTIONS = ((socket.IPPROTO_TCP, socket.TCP_NODELAY, 1),)


@dataclass(frozen=True)
class BrokerAddress:
    """Where the broker is and how to log in."""

    host: str
    port: int
    username: str | None
    password: str | None
    tls: bool

    @classmethod
    def parse(cls, url: str) -> BrokerAddress:
        """Read ``mqtt://[user:password@]host[:port]`` or ``mqtts://...``."""
        parts = urlsplit(url)
        if parts.scheme not in ("mqtt", "mqtts") or not parts.hostname:
            raise ConfigError(f"MQTT URL must look like mqtt://host:1883, got {url!r}")
        try:
            port = parts.port or (8883 if parts.scheme == "mqtts" else 1883)
        except ValueError as exc:
            raise ConfigError(f"MQTT URL has a bad port: {url!r}") from exc
        return cls(parts.hostname, port, unquote(parts.username) if parts.username else None,
                   unquote(parts.password) if parts.password else None, parts.scheme == "mqtts")

    def tls_context(self, ca_file: str | None = None) -> ssl.SSLContext | None:
        """The TLS context for ``mqtts://`` (None for plain ``mqtt://``), trusting ``ca_file`` if given."""
        if not self.tls:
            return None
        try:
            return ssl.create_default_context(cafile=ca_file)
        except (OSError, ssl.SSLError) as exc:
            raise ConfigError(f"cannot load the CA certificate {ca_file!r}: {exc}") from exc

    def __str__(self) -> str:  # never shows the password
        user = f"{self.username}@" if self.username else ""
        return f"{'mqtts' if self.tls else 'mqtt'}://{user}{self.host}:{self.port}"


#: Most brokers in one list.
MAX_BROKERS = 16


class Brokers:
    """Several brokers of one cluster, ``mqtt://a:1883,mqtt://b:1883``: a client connects to the one
    that took its last connection, and on a refusal tries the next (failover).

    Every URL names the same kind of link (all ``mqtt://`` or all ``mqtts://``); a login given in
    one applies to each that gives none.
    """

    def __init__(self, addresses: tuple[BrokerAddress, ...]) -> None:
        if not addresses:
            raise ConfigError("no broker given")
        self.addresses = addresses
        self._good = 0

    @classmethod
    def parse(cls, text: str) -> Brokers:
        """Read one URL or a comma-separated list of them."""
        if not isinstance(text, str):
            raise ConfigError(f"MQTT URL must be a string, got {type(text).__name__}")
        urls = [u.strip() for u in text.split(",")]
        if len(urls) > MAX_BROKERS:
            raise ConfigError(f"at most {MAX_BROKERS} brokers, got {len(urls)}")
        if any(not u for u in urls):
            raise ConfigError(f"MQTT URL list has an empty entry: {text!r:.200}")
        addresses = [BrokerAddress.parse(u) for u in urls]
        if len({a.tls for a in addresses}) > 1:
            raise ConfigError("MQTT URLs in one list must all be mqtt:// or all mqtts://")
        login = next((a for a in addresses if a.username), None)
        if login is not None:
            addresses = [a if a.username else replace(a, username=login.username, password=login.password)
                         for a in addresses]
        return cls(tuple(addresses))

    def tls_context(self, ca_file: str | None = None) -> ssl.SSLContext | None:
        """As :meth:`BrokerAddress.tls_context` (the list shares one kind of link)."""
        return self.addresses[0].tls_context(ca_file)

    def with_password(self, password: str) -> Brokers:
        """The same brokers, logging in with ``password``."""
        return Brokers(tuple(replace(a, password=password) for a in self.addresses))

    def order(self) -> list[BrokerAddress]:
        """The brokers to try, the one that took the last connection first."""
        k = self._good
        return [*self.addresses[k:], *self.addresses[:k]]

    def took(self, address: BrokerAddress) -> None:
        """``address`` took a connection: try it first next time."""
        self._good = self.addresses.index(address)

    def lost(self, address: BrokerAddress) -> None:
        """A session on ``address`` failed: try the next one first (it may be down for good)."""
        if len(self.addresses) > 1 and self.addresses[self._good] == address:
            self._good = (self._good + 1) % len(self.addresses)

    @property
    def current(self) -> BrokerAddress:
        """The broker tried first."""
        return self.addresses[self._good]

    def __str__(self) -> str:  # never shows a password
        return ",".join(str(a) for a in self.addresses)
