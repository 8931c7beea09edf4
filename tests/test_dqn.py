"""DQN learns the optimal path on small courses with fixed seeds; models save and load."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("torch")

from gridcourier.errors import ConfigError, ModelError
from gridcourier.grid import Course
from gridcourier.rl.bfs import distances_from
from gridcourier.rl.course import parse_text_map
from gridcourier.rl.dqn import DQNConfig, DQNModel, train
from gridcourier.rl.env import GridMDP
from gridcourier.rl.generate import maze_course, random_course, room_course, spiral_course, u_trap_course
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


@pytest.mark.parametrize("course", [
    spiral_course(15), maze_course(21, 3), room_course(16, 1), u_trap_course(16, 2),
], ids=["spiral-15", "maze-21", "room-16", "u-trap-16"])
def test_dqn_is_not_fooled_by_deceptive_courses(course: Course) -> None:
    """Where the Manhattan distance points through the walls, the DQN still finds the shortest
    path (it never sees BFS: the judge is applied afterwards)."""
    result, _ = train(course, DQNConfig(seed=0, max_steps=1_000_000))
    assert result.converged and result.optimal, result.summary()


@settings(max_examples=40, deadline=None)
@given(size=st.integers(2, 16), density=st.floats(0.0, 0.4), course_seed=st.integers(0, 10_000),
       gamma=st.sampled_from([0.9, 0.99, 0.998, 1.0]))
def test_the_shaped_values_are_never_above_zero_and_keep_the_shortest_path(
        size: int, density: float, course_seed: int, gamma: float) -> None:
    """Shaping keeps the optimal policy, and the linear network's start at 0 is optimistic."""
    course = random_course(size, size, density, course_seed)
    mdp = GridMDP.from_course(course)
    dist = distances_from(course, course.destination)
    value = np.full(mdp.n_states, -1e9)  # cells that cannot arrive (obstacles) are never entered
    for cell, d in dist.items():
        value[mdp.index(cell)] = -float(d) if gamma == 1.0 else -(1 - gamma ** d) / (1 - gamma)
    phi_gap = mdp.shaping(gamma)  # gamma * phi(s') - phi(s)
    q_true = mdp.reward + np.where(mdp.terminal, 0.0, gamma * value[mdp.next_state])
    rows_i, cols_i = np.divmod(np.arange(mdp.n_states), size)
    m = np.abs(rows_i - course.destination[0]) + np.abs(cols_i - course.destination[1])
    phi = -m.astype(float) if gamma == 1.0 else -(1 - gamma ** m) / (1 - gamma)
    assert np.allclose(phi_gap, gamma * phi[mdp.next_state] - phi[:, None], atol=1e-4)
    for cell in dist:
        if cell == course.destination:
            continue
        s = mdp.index(cell)
        shaped_q = mdp.reward[s] + phi_gap[s] + np.where(mdp.terminal[s], 0.0,
                                                          gamma * (value - phi)[mdp.next_state[s]])
        reachable = value[mdp.next_state[s]] > -1e8
        assert (shaped_q[reachable] <= 1e-4).all(), (cell, shaped_q)
        best = np.flatnonzero(np.isclose(q_true[s], q_true[s].max(), atol=1e-5))
        assert int(np.argmax(np.where(reachable, shaped_q, -np.inf))) in best


def test_dqn_with_hidden_layers_still_learns_and_round_trips(tmp_path: Path) -> None:
    """The first sessions' network (one-hot -> 64 ReLU -> 4, Adam on the Huber loss) is kept."""
    course = COURSES["wall-6x6"]
    config = DQNConfig(seed=0, hidden=64, batch_size=512, target_sync_every=50, check_every=50,
                       hold_syncs_per_move=0.0, gamma=1.0)
    result, model = train(course, config)
    assert result.optimal, result.summary()
    model.save(tmp_path / "mlp.pt")
    assert DQNModel.load(tmp_path / "mlp.pt").greedy_path() == result.path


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
        DQNConfig(batch_size=-1)
    with pytest.raises(ConfigError, match="device"):
        DQNConfig(device="tpu")
    with pytest.raises(ConfigError, match="hidden"):
        DQNConfig(hidden=-1)
    with pytest.raises(ConfigError, match="lr"):
        DQNConfig(lr=1.5)


def test_rl_import_does_not_import_torch() -> None:
    code = ("import sys, gridcourier.rl, gridcourier.rl.course, gridcourier.rl.qlearning; "
            "import gridcourier.rl.cli, gridcourier.rl.env, gridcourier.rl.training; "
            "import gridcourier.rl.dqn; sys.exit(1 if 'torch' in sys.modules else 0)")
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
