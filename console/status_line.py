"""The one-line status bar: course, cursor, links. Redrawn in place, never re-laid out, since it
changes on every cursor move and a layout pass would repaint the whole screen."""

from __future__ import annotations

from rich.text import Text
from textual.widget import Widget

from gridcourier.console.literal import literal


class StatusLine(Widget):
    """A fixed one-line text."""

    DEFAULT_CSS = """
    StatusLine { height: 1; background: $boost; padding: 0 1; }
    """

    def __init__(self, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.text = ""

    def show(self, text: str) -> None:
        """Show ``text`` (a no-op when it is what is shown)."""
        if text != self.text:
            self.text = text
            self.refresh()

    def render(self) -> Text:
        """The text, literally (it holds addresses and details from the broker)."""
        return Text(literal(self.text, oneline=True), no_wrap=True, overflow="ellipsis")
