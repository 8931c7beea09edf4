"""The connection settings dialog: broker URL, robot id, jsonblob URL, signing key file."""

from __future__ import annotations

from dataclasses import fields

from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Grid, Vertical
from textual.screen import ModalScreen
from textual.widgets import Input, Label, Static

from gridcourier.console.settings import ConsoleSettings, updated
from gridcourier.errors import GridcourierError


class SettingsDialog(ModalScreen[ConsoleSettings | None]):
    """Edit the settings; enter validates and applies (and saves them), escape cancels."""

    BINDINGS = [Binding("escape", "cancel", "Cancel")]
    DEFAULT_CSS = """
    SettingsDialog { align: center middle; }
    SettingsDialog > Vertical { width: 76; max-width: 100%; height: auto; border: round $accent;
                                 padding: 0 1; background: $panel; }
    SettingsDialog Grid { grid-size: 2; grid-columns: 10 1fr; height: auto; grid-rows: 1; }
    SettingsDialog #error { color: $error; height: auto; }
    """

    def __init__(self, settings: ConsoleSettings) -> None:
        super().__init__()
        self.settings = settings

    def compose(self) -> ComposeResult:
        """One field per setting."""
        with Vertical():
            yield Static("Connections (enter applies and saves, escape cancels)")
            with Grid():
                for f in fields(ConsoleSettings):
                    yield Label(f.name)
                    yield Input(getattr(self.settings, f.name), id=f"set-{f.name}", compact=True,
                                password=False)
            yield Static("", id="error", markup=False)

    def on_input_submitted(self, event: Input.Submitted) -> None:
        """Validate all fields and close."""
        changes = {f.name: self.query_one(f"#set-{f.name}", Input).value.strip()
                   for f in fields(ConsoleSettings)}
        try:
            self.dismiss(updated(self.settings, **changes))
        except (GridcourierError, ValueError) as exc:
            self.query_one("#error", Static).update(str(exc))

    def action_cancel(self) -> None:
        """Close without a change."""
        self.dismiss(None)
