"""SVG snapshots of the console's main screens (pytest-textual-snapshot); seeded data, fixed clock.

Update after an intended change with ``pytest tests/test_console_snapshots.py --snapshot-update``
and look at the SVGs in ``tests/__snapshots__/`` before committing them.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from console_helpers import text_of, wait_for
from textual.pilot import Pilot
from textual.widgets import TabbedContent

from gridcourier.console.app import ConsoleApp
from gridcourier.console.messages import RobotMessage
from gridcourier.console.settings import ConsoleSettings
from gridcourier.protocol import Telemetry
from gridcourier.rl import qlearning
from gridcourier.rl.course import load_course

WAREHOUSE = Path(__file__).resolve().parent.parent / "examples" / "warehouse.txt"
SIZE = (80, 24)


def make_app() -> ConsoleApp:
    return ConsoleApp(load_course(WAREHOUSE), settings=ConsoleSettings(), clock=lambda: 100.0,
                      torch_present=True)


def test_editor(snap_compare: Any) -> None:
    assert snap_compare(make_app(), terminal_size=SIZE)


def test_editor_after_edits(snap_compare: Any) -> None:
    assert snap_compare(make_app(), press=["l", "j", "j", "j", "j", "space", "right", "s", "right"],
                        terminal_size=SIZE)


def test_result_with_path(snap_compare: Any) -> None:
    app = make_app()

    async def trained(pilot: Pilot[Any]) -> None:
        result, _ = qlearning.train(app.draft.course(), qlearning.QConfig(seed=0))
        app.show_result(replace(result, seconds=0.0042))
        app.panel("q").finished(replace(result, seconds=0.0042))
        app.query_one("#side", TabbedContent).active = "tab-result"
        await pilot.pause()

    assert snap_compare(app, terminal_size=SIZE, run_before=trained)


def test_robot_telemetry(snap_compare: Any) -> None:
    app = make_app()

    async def telemetry(pilot: Pilot[Any]) -> None:
        app.post_message(RobotMessage("courier-1", "availability", "online"))
        for i, cell in enumerate([[0, 0], [1, 0], [2, 0]]):
            app.post_message(RobotMessage("courier-1", "telemetry", Telemetry.from_dict({
                "state": "driving", "cell": cell, "next_cell": [cell[0] + 1, 0], "heading": 3,
                "ticks": [58 * i, 59 * i], "duty": [0.4 + 0.05 * i, 0.38], "pid_error": [1.5 - i, 0.5],
                "move": i, "moves": 13, "plan_id": "p1"})))
        app.query_one("#side", TabbedContent).active = "tab-robot"
        await wait_for(pilot, lambda: "move 2 of 13" in text_of(app, "#robot-status"), 10, "telemetry")
        await pilot.pause()

    assert snap_compare(app, terminal_size=SIZE, run_before=telemetry)


def test_help(snap_compare: Any) -> None:
    assert snap_compare(make_app(), press=["question_mark"], terminal_size=SIZE)


def test_new_course_dialog(snap_compare: Any) -> None:
    assert snap_compare(make_app(), press=["n"], terminal_size=SIZE)
