"""The console in a browser: ``gridcourier console --web`` served by textual-serve, driven by a
real headless Chromium over the DevTools protocol: the page loads, a key press trains, the path
appears on the grid."""

from __future__ import annotations

import asyncio
import base64
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from mosquitto import free_port
from pngread import read_png

pytest.importorskip("textual_serve")
aiohttp = pytest.importorskip("aiohttp")

GRID = (8, 35, 300, 230)  # x0, y0, x1, y1 of the course's cells on a 1280x800 window (inside the border)


def _wait_port(port: int, proc: subprocess.Popen[bytes], what: str, timeout_s: float = 30) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"{what} exited with {proc.returncode}")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            return
        except OSError:
            time.sleep(0.05)
    raise AssertionError(f"{what} did not listen on {port}")


def printed_address(server: subprocess.Popen[str]) -> str:
    """The address with the token, as the server prints it once on starting."""
    assert server.stdout is not None
    line = server.stdout.readline()
    assert line.startswith("console on http://") and "?token=" in line, line
    return line.split()[2]


def orange_on_grid(png: bytes) -> int:
    """Pixels of the path's orange arrows inside the grid."""
    _, _, rows = read_png(png)
    x0, y0, x1, y1 = GRID
    count = 0
    for y in range(y0, y1):
        row = rows[y]
        for x in range(x0, x1):
            r, g, b = row[3 * x], row[3 * x + 1], row[3 * x + 2]
            count += r > 170 and 80 < g < 200 and b < 90
    return count


class DevTools:
    """The few DevTools protocol calls the test needs, over Chromium's websocket."""

    def __init__(self, ws: Any) -> None:
        self.ws, self.n = ws, 0

    async def call(self, method: str, **params: Any) -> dict[str, Any]:
        self.n += 1
        await self.ws.send_json({"id": self.n, "method": method, "params": params})
        while True:
            message = await self.ws.receive_json()
            if message.get("id") == self.n:
                assert "error" not in message, message
                return dict(message.get("result", {}))

    async def evaluate(self, expression: str) -> Any:
        return (await self.call("Runtime.evaluate", expression=expression))["result"].get("value")

    async def screenshot(self) -> bytes:
        return base64.b64decode((await self.call("Page.captureScreenshot", format="png"))["data"])

    async def press(self, key: str) -> None:
        code = {"1": ("Digit1", 49)}[key]
        await self.call("Input.dispatchKeyEvent", type="keyDown", key=key, text=key, code=code[0],
                        windowsVirtualKeyCode=code[1])
        await self.call("Input.dispatchKeyEvent", type="keyUp", key=key, code=code[0],
                        windowsVirtualKeyCode=code[1])


async def until_shot(tools: DevTools, check: Any, timeout_s: float, what: str) -> bytes:
    """Screenshots until ``check(png)`` holds; the last one."""
    deadline = time.monotonic() + timeout_s
    while True:
        png = await tools.screenshot()
        if check(png):
            return png
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.2)


def test_the_console_in_a_browser_trains_and_shows_the_path(tmp_path: Path) -> None:
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.fail("chromium is not installed (make test installs it: scripts/test-tools.sh)")
    web, debug = free_port(), free_port()
    env = {**os.environ, "XDG_STATE_HOME": str(tmp_path / "state"),
           "GRIDCOURIER_CONSOLE_CONFIG": str(tmp_path / "console.toml")}
    exe = Path(sys.executable).parent / "gridcourier"
    server = subprocess.Popen([str(exe), "console", "--web", "--port", str(web)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    browser = subprocess.Popen([chromium, "--headless=new", "--no-sandbox", "--disable-gpu",
                                f"--remote-debugging-port={debug}", f"--user-data-dir={tmp_path / 'chrome'}",
                                "--window-size=1280,800", "about:blank"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        address = printed_address(server)
        _wait_port(web, server, "the web console")
        _wait_port(debug, browser, "chromium")

        async def drive() -> tuple[bytes, bytes]:
            async with aiohttp.ClientSession() as http:
                targets = await (await http.get(f"http://127.0.0.1:{debug}/json/list")).json()
                page = next(t for t in targets if t["type"] == "page")
                async with http.ws_connect(page["webSocketDebuggerUrl"], max_msg_size=0) as ws:
                    tools = DevTools(ws)
                    await tools.call("Page.enable")
                    await tools.call("Page.navigate", url=address)
                    deadline = time.monotonic() + 30
                    while not await tools.evaluate(
                            "document.body.classList.contains('-first-byte') && "
                            "!!document.querySelector('.xterm-helper-textarea')"):
                        assert time.monotonic() < deadline, "the page never drew the console"
                        await asyncio.sleep(0.1)
                    # the app has drawn its grid: the obstacles' grey is there, no path yet
                    before = await until_shot(tools, lambda png: _grey_on_grid(png) > 200, 30, "the grid")
                    await tools.evaluate("document.querySelector('.xterm-helper-textarea').focus()")
                    await tools.press("1")
                    after = await until_shot(tools, lambda png: orange_on_grid(png) > 50, 60, "the path")
                    return before, after

        before, after = asyncio.run(drive())
    finally:
        browser.terminate()
        server.terminate()
        browser.wait(timeout=10)
        server.wait(timeout=10)
    assert orange_on_grid(before) == 0
    assert orange_on_grid(after) > 50
    (tmp_path / "after.png").write_bytes(after)


def _grey_on_grid(png: bytes) -> int:
    _, _, rows = read_png(png)
    x0, y0, x1, y1 = GRID
    return sum(1 for y in range(y0, y1) for x in range(x0, x1)
               if 150 < rows[y][3 * x] < 220 and abs(rows[y][3 * x] - rows[y][3 * x + 2]) < 8)
