"""Waiting on a positive signal in tests: poll a condition, and fail loudly when it never holds."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable


async def until(check: Callable[[], object], timeout_s: float, what: str, *, every_s: float = 0.02) -> None:
    """Return once ``check()`` is true; AssertionError naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not check():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s}s waiting for {what}")
        await asyncio.sleep(every_s)


def until_sync(check: Callable[[], object], timeout_s: float, what: str, *, every_s: float = 0.02) -> None:
    """As :func:`until`, for code outside an event loop."""
    deadline = time.monotonic() + timeout_s
    while not check():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s}s waiting for {what}")
        time.sleep(every_s)
