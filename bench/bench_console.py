"""Console responsiveness (headless Textual, Pilot): keypress-to-repaint on a 100x100 course, and the
UI event loop's lag while DQN trains in its worker thread.

Baselines in the same run: the same keypress on a 10x10 course, and the loop's lag while idle.
Targets (issue 4): keypress-to-repaint median under 30 ms; loop lag p99 under 50 ms while DQN trains.

Run: python bench/bench_console.py [--presses 200] [--dqn-seconds 10]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT))

from common import machine  # noqa: E402
from common import percentile as pct  # noqa: E402
from textual import events  # noqa: E402

from gridcourier.console.app import ConsoleApp  # noqa: E402
from gridcourier.console.settings import ConsoleSettings  # noqa: E402
from gridcourier.grid import Course  # noqa: E402
from gridcourier.rl.generate import random_course, spiral_course  # noqa: E402


async def keypress_to_repaint(side: int, presses: int, course: Course | None = None,
                              keys: list[str] | None = None) -> list[float]:
    """Milliseconds from a key event reaching the app to the repaint's terminal bytes being rendered.

    The headless driver draws nothing, so the app's display hook is wrapped: it renders each
    screen update to the escape sequences a terminal would get, and stamps the time. ``course``
    and ``keys`` (default: a random ``side`` square and a round of moves and toggles, checked to
    have been applied) let another benchmark press its own keys on its own course.
    """
    edit = keys is None
    app = ConsoleApp(course or random_course(side, side, 0.25, seed=1), settings=ConsoleSettings(),
                     torch_present=True)
    times: list[float] = []
    painted: list[float] = []

    def display(screen: Any, renderable: Any) -> None:
        if renderable is not None and hasattr(renderable, "render_segments"):
            renderable.render_segments(app.console)
            painted.append(time.perf_counter())

    async with app.run_test(size=(120, 40)) as pilot:
        await pilot.pause()
        home = (app.draft.rows // 2, app.draft.cols // 2)  # away from the source: every toggle is taken
        app.grid.move_cursor(home)
        await pilot.pause()
        app._display = display  # type: ignore[method-assign]
        keys = keys or ["l", "j", "space", "h", "k", "space"]
        for i in range(presses):
            key = keys[i % len(keys)]
            painted.clear()
            t0 = time.perf_counter()
            app.post_message(events.Key(key, " " if key == "space" else key if len(key) == 1 else None))
            deadline = t0 + 2
            while not painted and time.perf_counter() < deadline:
                await asyncio.sleep(0)
            if painted:
                times.append((painted[0] - t0) * 1000)
            await pilot.pause(0.02)
        if not edit:
            return times
        # the keys really edited: each round of six toggles two cells
        r, c = home
        after = [(r, c), (r, c + 1), (r + 1, c + 1), (r + 1, c + 1), (r + 1, c), (r, c)][presses % len(keys)]
        if app.grid.cursor != after or app.draft.revision != 2 * (presses // len(keys)) + (presses % 6 > 2):
            raise SystemExit(f"keys were not applied: cursor {app.grid.cursor}, "
                             f"revision {app.draft.revision}")
    return times


async def loop_lag(seconds: float, train_dqn: bool) -> tuple[list[float], dict[str, Any]]:
    """Oversleep of a 10 ms timer in the app's loop (ms), optionally while DQN trains.

    A 60x60 spiral (a 1,857-move corridor), because DQN finishes a random 100x100 in about 8 s:
    the run must outlast the window.
    """
    app = ConsoleApp(spiral_course(60), settings=ConsoleSettings(), torch_present=True)
    lags: list[float] = []
    info: dict[str, Any] = {}
    async with app.run_test(size=(120, 40)) as pilot:
        await pilot.pause()
        if train_dqn:
            app.query_one("#dqn-max_steps", expect_type=None).value = "100000000"  # type: ignore[attr-defined]
            await pilot.press("2")
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            t0 = time.perf_counter()
            await asyncio.sleep(0.01)
            lags.append((time.perf_counter() - t0 - 0.01) * 1000)
        if train_dqn:
            info["training"] = app.panel("dqn").running
            if not info["training"]:
                raise SystemExit("DQN finished inside the window: the lag was not measured under load")
            info["progress_reports"] = len(app.panel("dqn").curve)
            await pilot.press("c")
            while app.panel("dqn").running:
                await pilot.pause(0.05)
    return lags, info


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presses", type=int, default=200)
    parser.add_argument("--dqn-seconds", type=float, default=10.0)
    args = parser.parse_args()
    print(f"machine: {machine()}")
    small = asyncio.run(keypress_to_repaint(10, args.presses))
    big = asyncio.run(keypress_to_repaint(100, args.presses))
    print("\nkeypress to repaint (ms)   median    p90    p99")
    for name, values in (("10x10 (baseline)", small), ("100x100", big)):
        p50, p90, p99 = statistics.median(values), pct(values, 0.9), pct(values, 0.99)
        print(f"  {name:<22} {p50:7.2f} {p90:6.2f} {p99:6.2f}")
    ratio = statistics.median(big) / statistics.median(small)
    verdict = "met" if statistics.median(big) < 30 else "NOT met"
    print(f"  100x100 / 10x10 median ratio {ratio:.2f}; target median < 30 ms: {verdict}")
    idle, _ = asyncio.run(loop_lag(args.dqn_seconds, False))
    busy, info = asyncio.run(loop_lag(args.dqn_seconds, True))
    print("\nUI loop lag, 10 ms timer (ms)  median    p99    max")
    for name, values in (("idle (baseline)", idle), ("DQN training spiral 60x60", busy)):
        print(f"  {name:<28} {statistics.median(values):6.2f} {pct(values, 0.99):6.2f} {max(values):6.2f}")
    verdict = "met" if pct(busy, 0.99) < 50 else "NOT met"
    print(f"  still training at the end: {info.get('training')}; curve points drawn: "
          f"{info.get('progress_reports')}; target p99 < 50 ms: {verdict}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
