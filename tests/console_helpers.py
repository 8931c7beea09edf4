"""Helpers for driving the console with Textual's Pilot."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import Any

from textual.pilot import Pilot
from textual.widgets import Static

from gridcourier.console.app import ConsoleApp
from gridcourier.console.status_line import StatusLine


async def wait_for(pilot: Pilot[Any], check: Callable[[], object], timeout_s: float = 20.0,
                   what: str = "condition", detail: Callable[[], object] | None = None) -> None:
    """Let the app run until ``check()`` is true; fail after ``timeout_s`` (showing ``detail()``)."""
    deadline = time.monotonic() + timeout_s
    while not check():
        if time.monotonic() > deadline:
            shown = f"; {detail()}" if detail is not None else ""
            raise AssertionError(f"timed out after {timeout_s}s waiting for {what}{shown}")
        await pilot.pause(0.02)
        await asyncio.sleep(0)


def text_of(app: ConsoleApp, selector: str) -> str:
    """The text a Static (or the status line) shows."""
    widget = app.screen.query_one(selector)
    if isinstance(widget, StatusLine):
        return widget.text
    assert isinstance(widget, Static)
    return str(widget.render())


async def train(pilot: Pilot[Any], app: ConsoleApp, algo: str, timeout_s: float = 60.0) -> None:
    """Press the training key of ``algo`` and wait for the result."""
    before = app.results.get(algo)
    await pilot.press("1" if algo == "q" else "2")
    await wait_for(pilot, lambda: app.results.get(algo) is not before and not app.panel(algo).running,
                   timeout_s, f"{algo} training")
