"""``console --web`` lets in only its operator: the token, the Host and Origin allow-lists, the
cap on sessions, and console processes that end with their session and with the server.

Against the real server process, over real HTTP and websockets from aiohttp's client.
"""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from mosquitto import free_port
from waiting import until

pytest.importorskip("textual_serve")
aiohttp = pytest.importorskip("aiohttp")

from gridcourier.console.web import Gate, allowed_hosts  # noqa: E402

EXE = str(Path(sys.executable).parent / "gridcourier")
SECRET = "hunter2-broker-password"


def children_of(pid: int) -> set[int]:
    """The live child processes of ``pid`` (from /proc), zombies left out."""
    out = set()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.add(int(entry.name))
    return out


@pytest.fixture
def server(tmp_path: Path) -> Iterator[tuple[subprocess.Popen[str], int, str]]:
    port = free_port()
    env = {**os.environ, "XDG_STATE_HOME": str(tmp_path / "state"),
           "GRIDCOURIER_CONSOLE_CONFIG": str(tmp_path / "console.toml"),
           "GRIDCOURIER_MQTT": f"mqtt://op:{SECRET}@127.0.0.1:{free_port()}"}
    proc = subprocess.Popen([EXE, "console", "--web", "--port", str(port), "--max-sessions", "1"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    try:
        assert "?token=" in line and SECRET not in line, line
        yield proc, port, line.split("?token=")[1].split()[0]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


async def test_only_the_operator_gets_in_and_every_console_ends(server: tuple[subprocess.Popen[str], int, str]
                                                                ) -> None:
    proc, port, token = server
    base = f"http://127.0.0.1:{port}"
    # unsafe: keep cookies from an IP address, as a browser does
    async with aiohttp.ClientSession(cookie_jar=aiohttp.CookieJar(unsafe=True)) as http:
        async def status(path: str, **headers: str) -> int:
            for _ in range(200):  # the server may still be binding
                try:
                    async with http.get(base + path, headers=headers, allow_redirects=False) as r:
                        return r.status
                except aiohttp.ClientConnectorError:
                    await asyncio.sleep(0.05)
            raise AssertionError("the web console never listened")

        assert await status("/") == 403                                    # no token
        assert await status("/?token=wrong") == 403
        assert await status(f"/?token={token}", Host="evil.example") == 403   # DNS rebinding
        assert await status(f"/?token={token}", Origin="http://evil.example") == 403
        async with http.get(f"{base}/?token={token}") as page:
            assert page.status == 200 and page.cookies["gridcourier_console"].value == token
        # the websocket: a foreign page's Origin is refused even with the operator's cookie
        with pytest.raises(aiohttp.WSServerHandshakeError):
            await http.ws_connect(f"ws://127.0.0.1:{port}/ws", headers={"Origin": "http://evil.example"})
        ws = await http.ws_connect(f"ws://127.0.0.1:{port}/ws", headers={"Origin": base})
        await until(lambda: children_of(proc.pid), 30, "a console process")
        (child,) = children_of(proc.pid)
        assert SECRET not in Path(f"/proc/{child}/cmdline").read_text()
        with pytest.raises(aiohttp.WSServerHandshakeError) as full:   # --max-sessions 1
            await http.ws_connect(f"ws://127.0.0.1:{port}/ws", headers={"Origin": base})
        assert full.value.status == 503
        await ws.close()                                                      # a tab closed early
        await until(lambda: not Path(f"/proc/{child}").exists() or not children_of(proc.pid), 30,
                    "the console to end with its session")
        ws = await http.ws_connect(f"ws://127.0.0.1:{port}/ws", headers={"Origin": base})
        await until(lambda: children_of(proc.pid), 30, "another console process")
        (child,) = children_of(proc.pid)
        proc.send_signal(signal.SIGTERM)
        await asyncio.to_thread(proc.wait, 30)
        await until(lambda: not Path(f"/proc/{child}").exists(), 30, "the console to end with the server")
        await ws.close()
    out, err = proc.communicate()
    assert SECRET not in out + err and token not in err


def test_the_gate_names_what_it_refuses() -> None:
    gate = Gate("t0k", allowed_hosts("127.0.0.1", 8000), max_sessions=1)
    assert gate.refusal("/", "localhost:8000", None, "t0k", None) is None
    assert gate.refusal("/ws", "127.0.0.1:8000", "http://localhost:8000", None, "t0k") is None
    assert gate.refusal("/static/app.js", "localhost:8000", None, None, None) is None
    assert gate.refusal("/", "localhost:8001", None, "t0k", None) == (403, "host 'localhost:8001' is not "
                                                                            "this console's")
    assert gate.refusal("/ws", "localhost:8000", "https://evil.example", None, "t0k")[0] == 403  # type: ignore[index]
    assert gate.refusal("/download/x", "localhost:8000", None, "t0k", None)[0] == 403  # type: ignore[index]
    gate.sessions = 1
    assert gate.refusal("/ws", "localhost:8000", None, None, "t0k")[0] == 503  # type: ignore[index]
    assert "0.0.0.0:8000" not in allowed_hosts("0.0.0.0", 8000)
    assert "robot.lan:8000" in allowed_hosts("0.0.0.0", 8000, ["robot.lan"])
