"""The installed ``gridcourier console`` in a real terminal (tmux), read back as a person sees it."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is not installed")

ROOT = Path(__file__).resolve().parent.parent
GRIDCOURIER = Path(sys.executable).parent / "gridcourier"


class Terminal:
    """One tmux session on a private server."""

    def __init__(self, socket: str) -> None:
        self.socket = socket

    def tmux(self, *args: str) -> str:
        return subprocess.run(["tmux", "-L", self.socket, *args], check=True, capture_output=True,
                              text=True).stdout

    def screen(self) -> str:
        return self.tmux("capture-pane", "-p", "-t", "gc")

    def keys(self, *keys: str) -> None:
        self.tmux("send-keys", "-t", "gc", *keys)

    def wait_for(self, text: str, timeout_s: float = 30.0) -> str:
        deadline = time.monotonic() + timeout_s
        while True:
            screen = self.screen()
            if text in screen:
                return screen
            if time.monotonic() > deadline:
                raise AssertionError(f"{text!r} never appeared; the screen was:\n{screen}")
            time.sleep(0.1)

    def wait_until(self, check: Callable[[str], bool], what: str, timeout_s: float = 30.0) -> str:
        """The first screen ``check`` accepts; AssertionError naming ``what`` after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            screen = self.screen()
            if check(screen):
                return screen
            if time.monotonic() > deadline:
                raise AssertionError(f"{what} never appeared; the screen was:\n{screen}")
            time.sleep(0.1)

    def alive(self) -> bool:
        return subprocess.run(["tmux", "-L", self.socket, "has-session", "-t", "gc"],
                              capture_output=True).returncode == 0


@pytest.fixture
def terminal(tmp_path: Path) -> Iterator[Terminal]:
    term = Terminal(f"gc-test-{uuid.uuid4().hex[:8]}")
    command = (f"cd {ROOT} && env GRIDCOURIER_CONSOLE_CONFIG={tmp_path / 'console.toml'} "
               f"TERM=xterm-256color XDG_STATE_HOME={tmp_path / 'state'} "
               f"{GRIDCOURIER} console examples/warehouse.txt -v; sleep 30")
    term.state = tmp_path / "state"  # type: ignore[attr-defined]
    term.tmux("new-session", "-d", "-s", "gc", "-x", "80", "-y", "24", command)
    try:
        yield term
    finally:
        subprocess.run(["tmux", "-L", term.socket, "kill-server"], capture_output=True)


def grid_rows(screen: str) -> list[str]:
    """The course rows as drawn: the text inside the grid's border, left of the side panel."""
    rows = []
    for line in screen.splitlines()[2:8]:
        rows.append(line.split("│")[1].rstrip())
    return rows


def test_console_in_tmux_edit_train_help_quit(terminal: Terminal) -> None:
    terminal.wait_for("Q-learning (tabular)")
    screen = terminal.wait_for("Quit")
    assert "6x8 'warehouse'" in screen and "Quit" in screen          # status line and footer
    before = grid_rows(screen)
    assert before[0].startswith("S · · ██") and before[4].endswith("██D")
    assert before[5].startswith("· ████")
    terminal.keys("j", "j", "j", "j", "j", "l", "Space")             # free [5, 1]
    screen = terminal.wait_for("[5,1]")
    assert grid_rows(screen)[5].startswith("· · ██")
    terminal.keys("u")                                               # and undo it
    terminal.keys("1")
    screen = terminal.wait_for("optimal")
    assert "path 13 (shortest 13) optimal" in screen

    def arrows(screen: str) -> int:
        drawn = "\n".join(grid_rows(screen))
        return sum(drawn.count(a) for a in "→↓↑←")

    # the status line and the grid's path can reach the terminal in different frames: wait for
    # the path (a loaded machine showed the result a frame before the arrows)
    terminal.wait_until(lambda s: arrows(s) == 12,  # 13 moves; the source hides the first arrow
                        "the path's 12 arrows")
    terminal.keys("?")
    terminal.wait_for("gridcourier console keys")
    terminal.keys("Escape")
    terminal.wait_for("Q-learning (tabular)")
    terminal.keys("C-q")
    deadline = time.monotonic() + 10
    while "Q-learning (tabular)" in terminal.screen():
        assert time.monotonic() < deadline, "the console did not quit on ctrl+q"
        time.sleep(0.1)
    # its log (-v: info) went to its file, never over its screen
    log = terminal.state / "gridcourier" / "gridcourier.console.log"  # type: ignore[attr-defined]
    screen = terminal.wait_for("console closed")
    assert f"(log: {log})" in screen.replace("\n", "")
    assert log.exists() and " INFO " not in screen
