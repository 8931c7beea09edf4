"""The console in a browser: ``gridcourier console --web`` serves the same Textual app through
textual-serve (each browser tab gets its own console process, driven over a websocket), for an
operator without a terminal. This module owns the textual_serve import.

The console can train, sign with the operator's key, publish and resume robots, so the server
lets in only the operator who started it::

    GET /?token=T   Host and Origin on the allow-list, T the per-launch secret
                    -> the page, and a cookie (HttpOnly, SameSite=Strict) holding T
    GET /ws         Host and Origin on the allow-list, the cookie (or ?token=T) -> a console
                    process, if fewer than ``max_sessions`` run; else 503
    anything else   403 (static files need only a good Host)

A page on another site cannot open the websocket (its Origin is not ours, and the browser sends
a SameSite=Strict cookie to no cross-site request), nor reach it by DNS rebinding (its Host is
not ours). Each console process is ended with its session, and every one with the server; the
broker URL (which may hold a password) reaches them in their environment, never on a command line.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import hmac
import logging
import os
import secrets
import shlex
import shutil
import signal
import socket
import sys
from collections.abc import Awaitable, Callable, Iterable
from pathlib import Path
from typing import Any

from gridcourier.console.settings import ConsoleSettings
from gridcourier.errors import ConfigError

log = logging.getLogger(__name__)

#: Consoles that may run at once (each is a process of about 250 MB).
MAX_SESSIONS = 4

#: The cookie that carries the token after the first page.
COOKIE = "gridcourier_console"

#: Seconds a console process gets to quit when its session ends, before it is killed.
QUIT_S = 3.0


def command(args: argparse.Namespace, settings: ConsoleSettings) -> str:
    """The shell command each browser session runs: this console, in this Python, same settings
    (the broker and blob URLs come through the environment: :func:`child_environment`)."""
    beside = Path(sys.executable).parent / "gridcourier"  # the installed command, in this environment
    exe = str(beside) if beside.exists() else shutil.which("gridcourier")
    if exe is None:
        raise ConfigError("--web needs the gridcourier command on PATH (pip install the project)")
    argv = [exe, "console"]
    if args.course:
        argv.append(args.course)
    if settings.robot:
        argv += ["--robot", settings.robot]
    if settings.fleet:
        argv += ["--fleet", settings.fleet]
    # exec: the shell textual-serve starts becomes the console, so a signal reaches the console
    return "exec " + shlex.join(argv)


def child_environment(settings: ConsoleSettings) -> dict[str, str]:
    """What the console processes read from their environment: the URLs that may hold secrets
    (a process's command line is readable by every user of the machine; its environment is not)."""
    out = {}
    if settings.mqtt:
        out["GRIDCOURIER_MQTT"] = settings.mqtt
    if settings.jsonblob:
        out["GRIDCOURIER_JSONBLOB"] = settings.jsonblob
    return out


def allowed_hosts(host: str, port: int, extra: Iterable[str] = ()) -> frozenset[str]:
    """``Host`` headers the server answers: the address it listens on, loopback's names when it
    listens there, and any named with ``--allow-host``; each with the port."""
    names = {host, *extra}
    if host in ("127.0.0.1", "localhost", "::1"):
        names |= {"127.0.0.1", "localhost", "[::1]"}
    if host in ("0.0.0.0", "::"):
        names |= {"127.0.0.1", "localhost", socket.gethostname()}
    return frozenset(f"{n}:{port}".lower() for n in names if n not in ("0.0.0.0", "::"))


class Gate:
    """The server's checks, apart from its I/O: which requests get in, and how many sessions run."""

    def __init__(self, token: str, hosts: frozenset[str], *, max_sessions: int = MAX_SESSIONS) -> None:
        self.token = token
        self.hosts = hosts
        self.max_sessions = max_sessions
        self.sessions = 0
        self.origins = frozenset(f"{scheme}://{h}" for h in hosts for scheme in ("http", "https"))

    def refusal(self, path: str, host: str | None, origin: str | None, token: str | None,
                cookie: str | None) -> tuple[int, str] | None:
        """``(status, why)`` for a request that may not have ``path``, else None."""
        if host is None or host.lower() not in self.hosts:
            return 403, f"host {host!r:.80} is not this console's"
        if path.startswith("/static/"):
            return None
        if origin is not None and origin.lower() not in self.origins:
            return 403, f"origin {origin!r:.80} is not this console's"
        if path not in ("/", "/ws"):
            return 403, "not served"
        given = token or cookie or ""
        if not hmac.compare_digest(given.encode(), self.token.encode()):
            return 403, "open the address printed when the console started (it holds the token)"
        if path == "/ws" and self.sessions >= self.max_sessions:
            return 503, f"{self.max_sessions} consoles are open already: close one"
        return None


def serve(args: argparse.Namespace, settings: ConsoleSettings) -> int:
    """Serve until Ctrl-C; ConfigError (one line, exit 2) for a bad or busy address."""
    if not 1 <= args.port <= 65535:
        raise ConfigError(f"--port must be 1-65535, got {args.port}")
    try:
        with socket.create_server((args.host, args.port)):
            pass
    except OSError as exc:
        raise ConfigError(f"cannot listen on {args.host}:{args.port}: {exc.strerror}") from exc
    try:
        from aiohttp import web
        from textual_serve.app_service import AppService
        from textual_serve.server import Server
    except ModuleNotFoundError:
        raise ConfigError("--web needs textual-serve (pip install 'gridcourier[web]')") from None
    token = secrets.token_urlsafe(24)
    gate = Gate(token, allowed_hosts(args.host, args.port, getattr(args, "allow_host", None) or ()),
                max_sessions=getattr(args, "max_sessions", None) or MAX_SESSIONS)
    os.environ.update(child_environment(settings))
    # the one place the token is shown: this terminal, once (never logged); the page's websocket
    # goes to this same address, so the cookie set here goes with it
    print(f"console on http://{args.host}:{args.port}/?token={token} (Ctrl-C stops it)", flush=True)
    children: set[AppService] = set()

    class GuardedServer(Server):
        """textual-serve behind the gate; its own banner (which showed the command) left out."""

        async def on_startup(self, app: Any) -> None:
            """Say nothing: the address was printed before."""

        async def on_shutdown(self, app: Any) -> None:
            """End every console still running."""
            await asyncio.gather(*(_end(child) for child in list(children)), return_exceptions=True)

        async def _make_app(self) -> Any:
            app = await super()._make_app()

            @web.middleware
            async def check(request: Any, handler: Callable[[Any], Awaitable[Any]]) -> Any:
                refused = gate.refusal(request.path, request.headers.get("Host"),
                                       request.headers.get("Origin"), request.query.get("token"),
                                       request.cookies.get(COOKIE))
                if refused is not None:
                    log.warning("web console refused %s %s: %s", request.method, request.path, refused[1])
                    raise _http_error(web, *refused)
                response = await handler(request)
                if request.path == "/" and isinstance(response, web.StreamResponse):
                    response.set_cookie(COOKIE, token, httponly=True, samesite="Strict", path="/")
                return response

            app.middlewares.append(check)  # (textual-serve registers on_startup and on_shutdown)
            return app

        async def handle_websocket(self, request: Any) -> Any:
            """One console process for this socket, ended (killed if it must be) with it."""
            socket_ = web.WebSocketResponse(heartbeat=15)
            gate.sessions += 1
            child: AppService | None = None
            try:
                await socket_.prepare(request)
                child = AppService(self.command, write_bytes=socket_.send_bytes, write_str=socket_.send_str,
                                   close=lambda: _close(socket_), download_manager=self.download_manager)
                children.add(child)
                query = request.query
                await child.start(_size(query.get("width"), 80), _size(query.get("height"), 24))
                await self._process_messages(socket_, child)
            except (asyncio.CancelledError, ConnectionError):
                pass
            except Exception:  # the boundary: one session's failure never takes the server down
                log.exception("web console session failed")
            finally:
                gate.sessions -= 1
                if child is not None:
                    children.discard(child)
                    await asyncio.shield(_end(child))
                with contextlib.suppress(Exception):
                    await socket_.close()
            return socket_

    server = GuardedServer(command(args, settings), host=args.host, port=args.port,
                           title="gridcourier console")
    server.serve()
    return 0


async def _close(socket_: Any) -> None:
    await socket_.close()


def _http_error(web: Any, status: int, text: str) -> Exception:
    return web.HTTPServiceUnavailable(text=text) if status == 503 else web.HTTPForbidden(text=text)


def _size(text: str | None, default: int) -> int:
    try:
        return max(10, min(500, int(text or default)))
    except ValueError:
        return default


async def _end(child: Any) -> None:
    """Ask a console process to quit; after ``QUIT_S`` kill it (one still starting, or one that
    ignores the request, would otherwise outlive its session and the server)."""
    process = getattr(child, "_process", None)
    with contextlib.suppress(Exception):
        await asyncio.wait_for(child.stop(), QUIT_S)
    if process is not None and process.returncode is None:
        with contextlib.suppress(ProcessLookupError):
            process.send_signal(signal.SIGKILL)
        with contextlib.suppress(Exception):
            await asyncio.wait_for(process.wait(), QUIT_S)
