"""The result: the learned path's directions and robot moves, its length against BFS, a comparison of
the two learners on this course, and where the plan was published."""

from __future__ import annotations

from collections import Counter

from rich import box
from rich.table import Table
from textual.app import ComposeResult
from textual.containers import Vertical
from textual.widgets import Static

from gridcourier.console.literal import literal
from gridcourier.decoder import decode
from gridcourier.grid import Direction
from gridcourier.rl.training import TrainResult

NAMES = {"q": "Q-learning", "dqn": "DQN"}
SHORT = {"q": "Q", "dqn": "DQN"}


def moves_text(directions: list[Direction], heading: Direction | None = None) -> str:
    """The robot moves of ``directions`` as the runtime decodes them, run-length compressed."""
    if not directions:
        return "(none: already at the destination)"
    moves = [m.value for m in decode(directions, heading if heading is not None else directions[0])]
    runs: list[str] = []
    i = 0
    while i < len(moves):
        j = i
        while j < len(moves) and moves[j] == moves[i]:
            j += 1
        runs.append(moves[i] if j - i == 1 else f"{moves[i]}x{j - i}")
        i = j
    counts = Counter(moves)
    tally = ", ".join(f"{counts[k]} {k}" for k in ("FORWARD", "RIGHT", "LEFT", "U-TURN") if counts[k])
    return f"{' '.join(runs)}\n({tally})"


def seconds_text(seconds: float) -> str:
    """A duration for people: milliseconds under a second."""
    return f"{seconds * 1000:.1f} ms" if seconds < 1 else f"{seconds:.2f} s"


class ResultPanel(Vertical):
    """The current plan and the learners' comparison."""

    DEFAULT_CSS = """
    ResultPanel { height: auto; padding: 0 1; }
    ResultPanel #summary { height: auto; }
    ResultPanel #compare { height: auto; margin-top: 1; }
    ResultPanel #published { height: auto; margin-top: 1; }
    """

    def __init__(self, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.compared: dict[str, TrainResult] = {}
        """The results in the comparison table."""

    def compose(self) -> ComposeResult:
        """Summary, comparison table, publish status."""
        yield Static("no plan yet: press 1 (Q-learning) or 2 (DQN)", id="summary", markup=False)
        yield Static("", id="compare")
        yield Static("", id="published", markup=False)

    def show(self, result: TrainResult, stale: bool = False, heading: Direction | None = None) -> None:
        """Show ``result`` as the current plan; its moves decoded from the robot's ``heading``
        (when known, else facing the first move)."""
        if result.path is None:
            text = f"{NAMES[result.algo]}: no path found in {result.steps:,} steps"
        else:
            extra = (result.path_length or 0) - (result.bfs_length or 0)
            verdict = "optimal" if result.optimal else f"NOT optimal (+{extra})"
            array = ",".join(str(int(d)) for d in result.directions)
            if len(array) > 120:
                array = array[:117] + "..."
            moves = moves_text(result.directions, heading)
            text = (f"{NAMES[result.algo]} plan: {result.path_length} moves, shortest "
                    f"{result.bfs_length}: {verdict}\narray [{array}]\n{moves}")
        if stale:
            text += "\n(the course changed since: retrain before publishing)"
        self.query_one("#summary", Static).update(text)

    def compare(self, results: dict[str, TrainResult]) -> None:
        """Fill the comparison table from the latest result of each learner."""
        table = Table(box=box.SIMPLE_HEAD, padding=(0, 1), pad_edge=False, show_edge=False)
        for name in ("", "time", "episodes", "steps", "moves"):
            table.add_column(name, justify="left" if not name else "right", no_wrap=True)
        for algo in ("q", "dqn"):
            r = results.get(algo)
            if r is None:
                continue
            moves = "-" if r.path_length is None else f"{r.path_length}/{r.bfs_length}"
            table.add_row(SHORT[algo], seconds_text(r.seconds), f"{r.episodes:,}", f"{r.steps:,}", moves)
        self.compared = {a: results[a] for a in results}
        self.query_one("#compare", Static).update(table)

    def published(self, lines: dict[str, str]) -> None:
        """Show each publish target's status."""
        # the details come from the network (an HTTP body, a broker's error): shown literally
        self.query_one("#published", Static).update(
            "\n".join(literal(f"{k}: {v}", oneline=True, limit=300) for k, v in lines.items()))
