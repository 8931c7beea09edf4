"""A learner's panel: its hyperparameters (editable), live progress and a learning curve."""

from __future__ import annotations

from dataclasses import fields
from typing import Any

from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical
from textual.widgets import Input, Label, Sparkline, Static

from gridcourier.console.result_panel import seconds_text
from gridcourier.errors import ConfigError
from gridcourier.rl.training import Progress, TrainResult

#: The hyperparameters each panel shows, in order (the rest keep their defaults).
FIELDS = {
    "q": ("alpha", "gamma", "epsilon_start", "n_agents", "max_steps", "seed"),
    "dqn": ("hidden", "lr", "batch_size", "target_sync_every", "max_steps", "seed"),
}
TITLES = {"q": "Q-learning (tabular)", "dqn": "DQN (torch)"}
#: Fields whose 0 means "chosen for the course" (shown and typed as ``auto``).
AUTO = {"q": ("gamma", "n_agents", "max_steps"), "dqn": ("lr", "batch_size")}


def config_class(algo: str) -> Any:
    """QConfig or DQNConfig (the DQN module imports torch only when it trains)."""
    if algo == "q":
        from gridcourier.rl.qlearning import QConfig

        return QConfig
    from gridcourier.rl.dqn import DQNConfig

    return DQNConfig


class TrainPanel(Vertical):
    """Hyperparameters, progress and curve of one learner."""

    DEFAULT_CSS = """
    TrainPanel { height: auto; padding: 0 1; }
    TrainPanel .title { text-style: bold; }
    TrainPanel Horizontal { height: 1; }
    TrainPanel Label { width: 18; }
    TrainPanel Input { width: 1fr; }
    TrainPanel .progress { height: 3; margin-top: 1; }
    TrainPanel Sparkline { height: 3; margin-top: 1; }
    """

    def __init__(self, algo: str, *, available: str | None = None, id: str | None = None) -> None:
        super().__init__(id=id)
        self.algo = algo
        self.unavailable = available
        """Why this learner cannot run here (torch missing), or None."""
        self.running = False
        self.curve: list[float] = []

    def compose(self) -> ComposeResult:
        """Title, one row per hyperparameter, progress, curve."""
        yield Static(TITLES[self.algo], classes="title")
        defaults = {} if self.unavailable else {f.name: f.default for f in fields(config_class(self.algo))}
        for name in FIELDS[self.algo]:
            with Horizontal():
                yield Label(name)
                value = defaults.get(name, "")
                shown = "auto" if name in AUTO[self.algo] and value == 0 else str(value)
                yield Input(shown, id=f"{self.algo}-{name}", compact=True,
                            disabled=bool(self.unavailable), select_on_focus=True)
        text = self.unavailable or f"press {'1' if self.algo == 'q' else '2'} to train"
        yield Static(text, classes="progress", id=f"{self.algo}-progress")
        yield Sparkline([], id=f"{self.algo}-curve")

    def config(self) -> Any:
        """The hyperparameters as a validated config; ConfigError naming a bad field."""
        if self.unavailable:
            raise ConfigError(self.unavailable)
        cls = config_class(self.algo)
        types = {f.name: f.type for f in fields(cls)}
        values: dict[str, Any] = {}
        for name in FIELDS[self.algo]:
            text = self.query_one(f"#{self.algo}-{name}", Input).value.strip()
            kind = types[name]
            if name in AUTO[self.algo] and text.lower() in ("auto", ""):
                text = "0"
            try:
                values[name] = float(text) if kind in (float, "float") else int(text.replace("_", ""))
            except ValueError:
                raise ConfigError(f"{self.algo} {name} must be a number, got {text!r}") from None
        return cls(**values)

    def _show(self, text: str) -> None:
        self.query_one(f"#{self.algo}-progress", Static).update(text)

    def started(self) -> None:
        """A run began."""
        self.running = True
        self.curve = []
        self._draw_curve()
        self._show("starting...")

    def progress(self, p: Progress) -> None:
        """Show one progress report and extend the curve (greedy path length, or return)."""
        length = "-" if p.path_length is None else str(p.path_length)
        ret = "-" if p.mean_return is None else f"{p.mean_return:.1f}"
        self._show(f"episode {p.episode:,}  steps {p.steps:,}\n"
                   f"epsilon {p.epsilon:.3f}  return {ret}\n"
                   f"path {length}  elapsed {p.elapsed_s:.2f}s   (c cancels)")
        if p.mean_return is not None:
            self.curve.append(p.mean_return)
            self._draw_curve()

    def _draw_curve(self) -> None:
        """One column per report, never stretched: a few reports stretched over the panel's width
        (a small course converges in a handful) drew as one solid block."""
        shown = self.curve[-200:]
        sparkline = self.query_one(f"#{self.algo}-curve", Sparkline)
        sparkline.styles.max_width = max(1, len(shown))
        sparkline.data = list(shown)

    def finished(self, result: TrainResult) -> None:
        """Show how the run ended."""
        self.running = False
        how = "cancelled" if result.cancelled else "converged" if result.converged else "budget spent"
        if result.path_length is None:
            verdict = "no path found"
        else:
            verdict = f"path {result.path_length} (shortest {result.bfs_length})"
            verdict += " optimal" if result.optimal else " NOT optimal"
        self._show(f"{how} in {seconds_text(result.seconds)}\n{result.episodes:,} episodes, "
                   f"{result.steps:,} steps\n{verdict}")

    def failed(self, reason: str) -> None:
        """Show why a run could not start or failed."""
        self.running = False
        self._show(reason)
