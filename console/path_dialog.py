"""A one-field dialog asking for a file path (open, save, export)."""

from __future__ import annotations

from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Vertical
from textual.screen import ModalScreen
from textual.widgets import Input, Static


class PathDialog(ModalScreen[str | None]):
    """Ask for a path; enter accepts, escape cancels."""

    BINDINGS = [Binding("escape", "cancel", "Cancel")]
    DEFAULT_CSS = """
    PathDialog { align: center middle; }
    PathDialog > Vertical { width: 70; max-width: 100%; height: auto; border: round $accent;
                             padding: 0 1; background: $panel; }
    """

    def __init__(self, title: str, initial: str = "") -> None:
        super().__init__()
        self.title_text = title
        self.initial = initial

    def compose(self) -> ComposeResult:
        """Title and the path field."""
        with Vertical():
            yield Static(f"{self.title_text} (enter accepts, escape cancels)")
            yield Input(self.initial, id="path", compact=True)

    def on_input_submitted(self, event: Input.Submitted) -> None:
        """Accept the path (an empty one cancels)."""
        self.dismiss(event.value.strip() or None)

    def action_cancel(self) -> None:
        """Close without a path."""
        self.dismiss(None)
