"""What the emulated GPIO daemons share: a listener on a free loopback port, a thread per client,
exact reads, and dying like a crashed daemon. Each daemon supplies ``_serve`` (its protocol)."""

from __future__ import annotations

import contextlib
import socket
import threading
from typing import Any


class SocketDaemon:
    """A loopback server; call :meth:`_listen` once (the daemons are dataclasses: in __post_init__)."""

    _notifiers: dict[int, Any]

    def _listen(self) -> None:
        self._server = socket.create_server(("127.0.0.1", 0))
        self.port: int = self._server.getsockname()[1]
        self._lock = threading.RLock()
        self._conns: list[socket.socket] = []
        self._alive = True
        threading.Thread(target=self._accept, daemon=True).start()

    def __enter__(self) -> Any:
        return self

    def __exit__(self, *exc: object) -> None:
        self.kill()

    def kill(self) -> None:
        """Die like a crashed daemon: every connection and the listener close at once."""
        with self._lock:
            self._alive = False
            for conn in self._conns:
                with contextlib.suppress(OSError):
                    conn.shutdown(socket.SHUT_RDWR)
                conn.close()
            self._conns.clear()
            self._notifiers.clear()
        # shutdown first: a thread blocked in accept() keeps a closed socket listening (Linux)
        with contextlib.suppress(OSError):
            self._server.shutdown(socket.SHUT_RDWR)
        self._server.close()

    def _accept(self) -> None:
        while self._alive:
            try:
                conn, _ = self._server.accept()
            except OSError:
                return
            with self._lock:
                if not self._alive:
                    conn.close()
                    return
                self._conns.append(conn)
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        raise NotImplementedError

    @staticmethod
    def _recv(conn: socket.socket, n: int) -> bytes | None:
        """Exactly ``n`` bytes, or None once the client has gone."""
        data = b""
        while len(data) < n:
            try:
                chunk = conn.recv(n - len(data))
            except OSError:
                return None
            if not chunk:
                return None
            data += chunk
        return data
