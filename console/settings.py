"""The console's connection settings: broker URL, robot id, jsonblob URL, signing key.

Each comes from, last one winning: the built-in default, the config file
(``$GRIDCOURIER_CONSOLE_CONFIG``, else ``~/.config/gridcourier/console.toml``), the environment
(``GRIDCOURIER_MQTT``, ``GRIDCOURIER_ROBOT``, ``GRIDCOURIER_JSONBLOB``, ``GRIDCOURIER_KEY_FILE``,
``GRIDCOURIER_MQTT_CA``),
then the command-line flags. The settings screen edits them and saves the file atomically.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from gridcourier.errors import ConfigError
from gridcourier.fileio import atomic_write_text
from gridcourier.mqtt_url import Brokers
from gridcourier.protocol import topic
from gridcourier.untrusted import load_toml_file

ENV = {"mqtt": "GRIDCOURIER_MQTT", "robot": "GRIDCOURIER_ROBOT", "jsonblob": "GRIDCOURIER_JSONBLOB",
       "key_file": "GRIDCOURIER_KEY_FILE", "ca_file": "GRIDCOURIER_MQTT_CA"}


@dataclass(frozen=True, kw_only=True)
class ConsoleSettings:
    """Where the console publishes and whom it watches."""

    mqtt: str = ""
    """Broker URL, ``mqtt://[user:pass@]host[:port]`` or ``mqtts://...``; empty for none."""
    robot: str = "courier-1"
    """The robot plans go to and whose telemetry is shown."""
    jsonblob: str = ""
    """A jsonblob-style collection (``.../api/jsonBlob``) or blob URL; empty for none."""
    key_file: str = ""
    """File holding the plan-signing key; empty to publish unsigned plans."""
    ca_file: str = ""
    """CA certificate of an ``mqtts://`` broker with a private CA; empty for the system's CAs."""
    fleet: str = ""
    """A fleet coordinator's name (``fleet serve --name``): new jobs go to it, a pickup and a
    drop-off, and it picks the robot; empty: jobs go to the watched robot."""

    def __post_init__(self) -> None:
        if self.mqtt:
            Brokers.parse(self.mqtt)
        topic(self.robot, "plan")  # validates the id
        if self.fleet:
            topic(self.fleet, "plan")  # a fleet's name is a robot-id-like word
        if self.jsonblob and not self.jsonblob.startswith(("http://", "https://")):
            raise ConfigError(f"jsonblob URL must start with http:// or https://, got {self.jsonblob!r}")

    def to_toml(self) -> str:
        """The settings as a TOML file (every value a basic string, escaped as TOML 1.0 says)."""
        return "".join(f"{f.name} = {toml_string(getattr(self, f.name))}\n" for f in fields(self))


_TOML_ESCAPES = {"\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r", '"': '\\"', "\\": "\\\\"}


def toml_string(text: str) -> str:
    """``text`` as a TOML basic string: quotes and backslashes escaped, every control character
    (newlines and tabs included, which TOML does not allow raw in one) written as an escape."""
    out = []
    for ch in text:
        if ch in _TOML_ESCAPES:
            out.append(_TOML_ESCAPES[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def xdg_home(variable: str, fallback: Path) -> Path:
    """An XDG base directory: ``$variable`` if it is an absolute path (the spec says to ignore a
    relative one), else ``fallback``."""
    value = os.environ.get(variable, "")
    return Path(value) if value and os.path.isabs(value) else fallback


def config_path() -> Path:
    """Where the console's settings file lives."""
    given = os.environ.get("GRIDCOURIER_CONSOLE_CONFIG")
    if given:
        return Path(given)
    return xdg_home("XDG_CONFIG_HOME", Path.home() / ".config") / "gridcourier" / "console.toml"


def log_to_file() -> Path:
    """Send the process's logs to the console's log file while the console owns the screen (a log
    line on standard error would be drawn over it); returns the file
    (``$XDG_STATE_HOME/gridcourier/gridcourier.console.log``)."""
    base = xdg_home("XDG_STATE_HOME", Path.home() / ".local" / "state") / "gridcourier"
    base.mkdir(parents=True, exist_ok=True)
    path = base / "gridcourier.console.log"
    root = logging.getLogger()
    for handler in list(root.handlers):
        root.removeHandler(handler)
    handler = logging.FileHandler(path, encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root.addHandler(handler)
    root.setLevel(min(root.level or logging.WARNING, logging.INFO))
    return path


def load_settings(path: Path | None = None, **flags: str | None) -> ConsoleSettings:
    """Settings from the file, the environment and ``flags`` (None flags are ignored)."""
    path = path or config_path()
    data: dict[str, Any] = {}
    if path.exists():
        data = load_toml_file(path, "console config", max_bytes=100_000, error=ConfigError)
    known = {f.name for f in fields(ConsoleSettings)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"console config {str(path)!r} has unknown key {unknown[0]!r}")
    for name, value in data.items():
        if not isinstance(value, str):
            raise ConfigError(f"console config {name} must be a string, got {value!r}")
    for name, var in ENV.items():
        if os.environ.get(var) is not None:
            data[name] = os.environ[var]
    data.update({k: v for k, v in flags.items() if v is not None})
    return ConsoleSettings(**data)


def save_settings(settings: ConsoleSettings, path: Path | None = None) -> Path:
    """Write ``settings`` atomically; returns the file written."""
    path = path or config_path()
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, settings.to_toml(), private=True)
    return path


def updated(settings: ConsoleSettings, **changes: str) -> ConsoleSettings:
    """A validated copy of ``settings`` with ``changes``."""
    return replace(settings, **changes)
