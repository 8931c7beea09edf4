"""DQN learns the optimal path on small courses with fixed seeds; models save and load."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch")

from gridcourier.errors import ConfigError, ModelError
from gridcourier.grid import Course
from gridcourier.rl.course import parse_text_map
from gridcourier.rl.dqn import DQNConfig, DQNModel, train
from gridcourier.rl.generate import random_course
from gridcourier.rl.training import Cancel, Progress

COURSES = {
    "corridor": Course(rows=1, cols=6, source=(0, 0), destination=(0, 5)),
    "open-5x5": Course(rows=5, cols=5, source=(4, 0), destination=(0, 4)),
    "wall-6x6": parse_text_map("S.....\n#####.\n......\n.#####\n......\n.....D\n"),
    "random-8x8": random_course(8, 8, 0.25, 11),
    "random-8x8-b": random_course(8, 8, 0.2, 12),
}


@pytest.mark.parametrize("name", sorted(COURSES))
@pytest.mark.parametrize("seed", [0, 1])
def test_dqn_reaches_the_optimal_path(name: str, seed: int) -> None:
    result, _ = train(COURSES[name], DQNConfig(seed=seed, max_steps=300_000))
    assert result.converged, result.summary()
    assert result.optimal, result.summary()


def test_dqn_reports_progress_and_cancels() -> None:
    cancel = Cancel()
    seen: list[Progress] = []

    def record(p: Progress) -> None:
        seen.append(p)
        if len(seen) == 2:
            cancel.set()

    result, _ = train(random_course(8, 8, 0.2, 3), DQNConfig(seed=0), on_progress=record, cancel=cancel)
    assert result.cancelled and len(seen) == 2
    assert seen[0].algo == "dqn" and seen[1].steps > seen[0].steps


def test_dqn_model_round_trip(tmp_path: Path) -> None:
    course = COURSES["wall-6x6"]
    result, model = train(course, DQNConfig(seed=0))
    file = tmp_path / "dqn.pt"
    model.save(file)
    loaded = DQNModel.load(file)
    assert loaded.course == course
    assert loaded.greedy_path() == result.path


def test_dqn_model_load_errors(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="does not exist"):
        DQNModel.load(tmp_path / "none.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a model")
    with pytest.raises(ModelError, match="not a gridcourier DQN model"):
        DQNModel.load(junk)


def test_dqn_config_validation() -> None:
    with pytest.raises(ConfigError, match="batch_size"):
        DQNConfig(batch_size=0)
    with pytest.raises(ConfigError, match="device"):
        DQNConfig(device="tpu")


def test_rl_import_does_not_import_torch() -> None:
    code = ("import sys, gridcourier.rl, gridcourier.rl.course, gridcourier.rl.qlearning; "
            "import gridcourier.rl.cli, gridcourier.rl.env, gridcourier.rl.training; "
            "import gridcourier.rl.dqn; sys.exit(1 if 'torch' in sys.modules else 0)")
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
