"""The watched robot: online or offline, state, move i of n, wheel ticks, PWM and PID error sparklines."""

from __future__ import annotations

from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical
from textual.widgets import Label, Sparkline, Static

from gridcourier.console.literal import literal
from gridcourier.console.robots import RobotView


def describe(view: RobotView | None, now: float, others: int = 0) -> str:
    """The robot's status as text (the panel's main block)."""
    if view is None:
        return "no robot seen yet\n(o sets the broker and robot id)"
    online = {True: "ONLINE", False: "OFFLINE", None: "?"}[view.online]
    age = view.age_s(now)
    age_text = "never" if age is None else f"{age:.1f}s ago"
    heading = view.heading.name if view.heading is not None else "?"
    cell = list(view.cell) if view.cell is not None else "?"
    lines = [f"{literal(view.robot_id, oneline=True, limit=64)}  {online}  last {age_text}",
             f"state {literal(view.state, oneline=True, limit=20)}  move {view.move} of {view.moves}",
             f"cell {cell} facing {heading}",
             f"ticks L {view.ticks[0]} R {view.ticks[1]}",
             f"PWM L {view.duty[0]:+.2f} R {view.duty[1]:+.2f}"]
    if view.pose_sigma is not None:
        sensors = literal(view.sensors or "?", oneline=True, limit=20)
        lines.append(f"estimate +-{view.pose_sigma[0]:.3f} cell +-{view.pose_sigma[1]:.2f} deg ({sensors})")
    if view.state == "lost":
        lines.append("LOST: put the robot on its cell, then r resumes")
    if view.fault:
        lines.append(f"FAULT: {literal(view.fault, oneline=True, limit=200)}")
    if view.signed_plans is False:
        lines.append("accepts unsigned plans")
    if view.events:
        last = view.events[-1]
        detail = last.reason or (list(last.cell) if last.cell else "")
        lines.append(literal(f"event {last.event} {detail}", oneline=True, limit=60))
    if others:
        lines.append(f"({others} other robot{'s' if others > 1 else ''}: t switches)")
    return "\n".join(lines)


class TelemetryPanel(Vertical):
    """Live robot telemetry."""

    DEFAULT_CSS = """
    TelemetryPanel { height: auto; padding: 0 1; }
    TelemetryPanel #robot-status { height: auto; }
    TelemetryPanel Horizontal { height: 1; }
    TelemetryPanel Label { width: 6; }
    TelemetryPanel Sparkline { width: 1fr; height: 1; }
    TelemetryPanel .keys { margin-top: 1; color: $text-muted; }
    """

    def compose(self) -> ComposeResult:
        """Status block and three sparklines."""
        yield Static(describe(None, 0.0), id="robot-status", markup=False)
        for name, label in (("duty-left", "PWM L"), ("duty-right", "PWM R"), ("pid-error", "PID e")):
            with Horizontal():
                yield Label(label)
                yield Sparkline([], id=name)
        yield Static("x stop  e e-stop  r resume", classes="keys")

    def show(self, view: RobotView | None, now: float, others: int = 0) -> None:
        """Redraw from ``view``."""
        self.query_one("#robot-status", Static).update(describe(view, now, others))
        if view is None:
            return
        self.query_one("#duty-left", Sparkline).data = list(view.duty_left)
        self.query_one("#duty-right", Sparkline).data = list(view.duty_right)
        self.query_one("#pid-error", Sparkline).data = list(view.pid_error)
