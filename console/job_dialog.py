"""A dialog asking for a delivery: its stops (place names or ROW,COL) and how to wait at each."""

from __future__ import annotations

from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Vertical
from textual.screen import ModalScreen
from textual.widgets import Input, Static

from gridcourier.console.literal import literal


class JobDialog(ModalScreen[tuple[str, str] | None]):
    """Ask for ``(stops, wait)``; enter in the last field accepts, escape cancels."""

    BINDINGS = [Binding("escape", "cancel", "Cancel")]
    DEFAULT_CSS = """
    JobDialog { align: center middle; }
    JobDialog > Vertical { width: 70; max-width: 100%; height: auto; border: round $accent;
                           padding: 0 1; background: $panel; }
    """

    def __init__(self, places: list[str], stops: str = "", wait: str = "confirm") -> None:
        super().__init__()
        self.places = places
        self.initial = (stops, wait)

    def compose(self) -> ComposeResult:
        """The two fields, and the course's places as a reminder."""
        known = ", ".join(self.places[:10]) + (", ..." if len(self.places) > 10 else "")
        with Vertical():
            yield Static("New delivery (enter accepts, escape cancels)", markup=False)
            yield Static(literal(f"places: {known}" if known else "no named places: give ROW,COL stops",
                                 oneline=True), markup=False)
            yield Input(self.initial[0], placeholder="stops: kitchen,lab,4,9", id="stops", compact=True)
            yield Input(self.initial[1], placeholder="wait: confirm or seconds, or one each: confirm,10,0",
                        id="wait", compact=True)

    def on_input_submitted(self, event: Input.Submitted) -> None:
        """From the stops field go to the wait field; from the wait field accept."""
        if event.input.id == "stops":
            self.query_one("#wait", Input).focus()
            return
        stops = self.query_one("#stops", Input).value.strip()
        self.dismiss((stops, event.value.strip() or "confirm") if stops else None)

    def action_cancel(self) -> None:
        """Close without a job."""
        self.dismiss(None)
