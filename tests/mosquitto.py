"""A real mosquitto broker on a free loopback port, for tests."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def free_port() -> int:
    """A TCP port nobody listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def mosquitto(folder: Path, config: str | None = None) -> Iterator[int]:
    """Start mosquitto on 127.0.0.1; yield its port; stop it. ``config`` replaces the default
    configuration (``{port}`` in it is the port)."""
    exe = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
    if not Path(exe).exists():
        raise RuntimeError("mosquitto is not installed (apt-get install mosquitto)")
    port = free_port()
    conf = folder / "mosquitto.conf"
    # set_tcp_nodelay: without it Nagle holds a small PUBLISH behind the peer's delayed ACK (~40 ms)
    default = "listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\nset_tcp_nodelay true\n"
    conf.write_text((config or default).replace("{port}", str(port)))
    # its log to a file: a pipe nobody reads fills up (64 kB, a few hundred connections logged)
    # and mosquitto then blocks on it, answering nobody
    log = folder / "mosquitto.log"
    with log.open("ab") as sink:
        proc = subprocess.Popen([exe, "-c", str(conf)], stdout=subprocess.DEVNULL, stderr=sink)
    try:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            except OSError as exc:
                if proc.poll() is not None:
                    raise RuntimeError(f"mosquitto exited: {log.read_text(errors='replace')}") from exc
                time.sleep(0.05)
        yield port
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()


def mosquitto_pid(folder: Path) -> int:
    """The process id of the mosquitto :func:`mosquitto` started in ``folder``."""
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                command = (proc / "cmdline").read_bytes()
            except OSError:
                continue
            if b"mosquitto" in command and str(folder).encode() in command:
                return int(proc.name)
    raise RuntimeError(f"no mosquitto found for {folder}")


class Broker:
    """A mosquitto that can be stopped and started again on the same port (fault injection).

    With ``persistent`` it keeps sessions and queued QoS 1 messages across restarts, like a
    production broker with ``persistence true``.
    """

    def __init__(self, folder: Path, *, persistent: bool = True, extra: str = "") -> None:
        self.folder = folder
        self.port = free_port()
        self.conf = folder / f"mosquitto-{self.port}.conf"
        lines = [f"listener {self.port} 127.0.0.1", "allow_anonymous true", "log_dest stderr",
                 "set_tcp_nodelay true"]
        if os.geteuid() == 0:
            lines.append("user root")  # else it drops to 'mosquitto', who cannot use the test's folder
        if persistent:
            lines += ["persistence true", f"persistence_location {folder}/", "autosave_interval 1"]
        else:
            lines.append("persistence false")
        self.conf.write_text("\n".join(lines) + "\n" + extra)
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def start(self) -> None:
        exe = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
        log = self.folder / f"mosquitto-{self.port}.log"  # a file, not a pipe: see mosquitto()
        with log.open("ab") as sink:
            self.proc = subprocess.Popen([exe, "-c", str(self.conf)], stdout=subprocess.DEVNULL, stderr=sink)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=0.2).close()
                return
            except OSError:
                if self.proc.poll() is not None:
                    detail = log.read_text(errors="replace")
                    raise RuntimeError(f"mosquitto exited at start: {detail}") from None
                time.sleep(0.05)
        raise RuntimeError("mosquitto did not start")

    def kill(self) -> None:
        """``kill -9``: no clean shutdown, no last words."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5)
        self.proc = None

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.proc = None
