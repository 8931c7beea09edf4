"""The console's actions as command-palette entries (title, help, callback), one per key."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from gridcourier.console.app import ConsoleApp


def palette_actions(app: ConsoleApp) -> list[tuple[str, str, Callable[[], Any]]]:
    """Every action of ``app``, so the palette finds all of them."""
    return [
        ("Train Q-learning", "learn a path with tabular Q-learning (1)", lambda: app.action_train("q")),
        ("Train DQN", "learn a path with DQN (2)", lambda: app.action_train("dqn")),
        ("Cancel training", "stop any training run (c)", app.action_cancel),
        ("Publish plan", "to the broker and the blob server (p)", app.action_publish),
        ("Stop robot", "x", lambda: app.action_robot("stop")),
        ("E-stop robot", "e", lambda: app.action_robot("estop")),
        ("Resume robot", "r", lambda: app.action_robot("resume")),
        ("Next robot", "watch the next robot on the broker (t)", app.action_next_robot),
        ("Replan", "from the robot's next cell (ctrl+r)", app.action_replan),
        ("New course", "rows, columns, density (n)", app.action_new_course),
        ("Open course", "ctrl+o", app.action_open),
        ("Save course", "ctrl+s", app.action_save),
        ("Undo", "u", app.action_undo),
        ("Redo", "y", app.action_redo),
        ("Export picture", "course, path and trail as SVG or PNG (ctrl+e)", app.action_export),
        ("Go to", "a place or ROW,COL (g)", app.action_goto),
        ("New job", "a delivery of stops to the robot (a)", app.action_new_job),
        ("Confirm stop", "the robot's job goes on (f)", app.action_confirm),
        ("Cancel job", "the robot's current job (ctrl+x)", app.action_cancel_job),
        ("Settings", "broker, robot, jsonblob, key (o)", app.action_settings),
        ("Help", "every key (?)", app.action_help),
    ]
