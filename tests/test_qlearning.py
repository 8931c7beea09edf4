"""Tabular Q-learning learns valid, optimal paths; it is seeded, reports progress and can stop."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gridcourier.errors import ConfigError, CourseError, ModelError
from gridcourier.grid import Course, directions_to_cells
from gridcourier.rl.bfs import distances_from, shortest_length, shortest_path
from gridcourier.rl.env import GridMDP
from gridcourier.rl.generate import maze_course, random_course, room_course, spiral_course, u_trap_course
from gridcourier.rl.qlearning import (
    QConfig,
    QModel,
    Replay,
    auto_gamma,
    train,
    untried_margin,
)
from gridcourier.rl.training import Cancel, Progress


def assert_valid_path(course: Course, path: list[tuple[int, int]] | None) -> None:
    """The path starts at the source, moves one cell at a time over free cells, ends at the destination."""
    assert path is not None
    assert path[0] == course.source and path[-1] == course.destination
    for a, b in itertools.pairwise(path):
        assert abs(a[0] - b[0]) + abs(a[1] - b[1]) == 1
        assert course.is_free(b)


@given(
    rows=st.integers(2, 15),
    cols=st.integers(2, 15),
    density=st.floats(0.0, 0.35),
    course_seed=st.integers(0, 10_000),
    seed=st.integers(0, 10_000),
)
def test_learned_path_is_valid_and_optimal(rows: int, cols: int, density: float, course_seed: int,
                                           seed: int) -> None:
    course = random_course(rows, cols, density, course_seed)
    result, _ = train(course, QConfig(seed=seed))
    assert result.converged
    assert_valid_path(course, result.path)
    assert result.path_length == shortest_length(course)
    assert result.optimal
    assert directions_to_cells(course.source, result.directions) == result.path


def test_same_seed_same_run() -> None:
    course = random_course(12, 12, 0.25, 5)
    a, qa = train(course, QConfig(seed=3))
    b, qb = train(course, QConfig(seed=3))
    assert a.path == b.path and a.steps == b.steps and a.episodes == b.episodes
    assert np.array_equal(qa.q, qb.q)


def test_progress_reports_and_curve() -> None:
    seen: list[Progress] = []
    course = random_course(10, 10, 0.2, 1)
    result, _ = train(course, QConfig(seed=0), on_progress=seen.append)
    assert seen and len(seen) == len(result.curve)
    assert [p.steps for p in seen] == sorted(p.steps for p in seen)
    assert seen[-1].path_length == result.path_length
    assert all(p.algo == "q" and 0.0 <= p.epsilon <= 1.0 and p.elapsed_s >= 0 for p in seen)


def test_cancel_stops_training_and_keeps_the_result() -> None:
    cancel = Cancel()
    course = random_course(60, 60, 0.2, 2)

    def stop_at_first(_: Progress) -> None:
        cancel.set()

    result, _ = train(course, QConfig(seed=0), on_progress=stop_at_first, cancel=cancel)
    assert result.cancelled and not result.converged
    assert len(result.curve) == 1


def test_budget_ends_training_without_convergence() -> None:
    course = random_course(40, 40, 0.2, 2)
    result, _ = train(course, QConfig(seed=0, max_steps=1000))
    assert not result.converged and not result.cancelled
    assert result.steps < 40_000


def test_source_is_destination_gives_empty_plan() -> None:
    course = Course(rows=3, cols=3, source=(1, 1), destination=(1, 1))
    result, model = train(course)
    assert result.path == [(1, 1)] and result.directions == [] and result.optimal
    assert model.greedy_path() == [(1, 1)]


def test_model_save_load_rederives_the_path(tmp_path: Path) -> None:
    course = random_course(9, 9, 0.3, 4)
    result, model = train(course, QConfig(seed=1))
    file = tmp_path / "q.npz"
    model.save(file)
    loaded = QModel.load(file)
    assert loaded.course == course
    assert loaded.greedy_path() == result.path


def test_model_load_errors(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="does not exist"):
        QModel.load(tmp_path / "none.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(ModelError, match="is not a gridcourier Q model"):
        QModel.load(bad)


@pytest.mark.parametrize(("kw", "name"), [({"alpha": 0.0}, "alpha"), ({"n_agents": -1}, "n_agents"),
                                          ({"patience": 0}, "patience"), ({"gamma": 1.5}, "gamma"),
                                          ({"optimism": "hope"}, "optimism")])
def test_config_rejects_out_of_range(kw: dict[str, float], name: str) -> None:
    with pytest.raises(ConfigError, match=name):
        QConfig(**kw)  # type: ignore[arg-type]


def test_partial_learning_rate_still_learns() -> None:
    course = random_course(8, 8, 0.2, 9)
    result, _ = train(course, QConfig(seed=0, alpha=0.5))
    assert result.optimal


def full_sweep(mdp: GridMDP, q: np.ndarray, seen: np.ndarray, gamma: float, alpha: float) -> None:
    """The reference update: replay every stored transition (the whole table) once."""
    bootstrap = (gamma * ~mdp.terminal).astype(np.float32)
    target = mdp.reward + bootstrap * q.max(axis=1)[mdp.next_state]
    if alpha == 1.0:
        np.copyto(q, target, where=seen)
    else:
        q += np.float32(alpha) * seen * (target - q)


@given(
    size=st.integers(2, 12),
    density=st.floats(0.0, 0.4),
    course_seed=st.integers(0, 10_000),
    seed=st.integers(0, 10_000),
    alpha=st.sampled_from([1.0, 0.5]),
    gamma=st.sampled_from([0.99, 1.0]),
)
def test_replaying_what_changed_gives_the_full_sweeps_table(size: int, density: float, course_seed: int,
                                                            seed: int, alpha: float, gamma: float) -> None:
    """Replay of only the new transitions and those into changed states tracks a full sweep of
    every stored transition: bit for bit with alpha 1, to float precision below it."""
    course = random_course(size, size, density, course_seed)
    mdp = GridMDP.from_course(course)
    rng = np.random.default_rng(seed)
    q0 = rng.uniform(0.0, 1e-4, size=(mdp.n_states, 4)).astype(np.float32)
    q0[mdp.destination] = 0.0
    ours, reference = q0.copy(), q0.copy()
    replay = Replay(mdp, ours, gamma, alpha)
    seen = np.zeros((mdp.n_states, 4), dtype=bool)
    for _ in range(60):
        taken = rng.integers(0, mdp.n_states * 4, size=int(rng.integers(0, 8)))
        replay.step(taken)
        seen.ravel()[taken] = True
        full_sweep(mdp, reference, seen, gamma, alpha)
        if alpha == 1.0:
            np.testing.assert_array_equal(ours, reference)
        else:
            np.testing.assert_allclose(ours, reference, rtol=0, atol=1e-4)


def test_a_large_course_is_learned_with_work_that_follows_the_frontier() -> None:
    """256x256 at 25%: optimal, and well under what sweeping the whole table took (22 s)."""
    course = random_course(256, 256, 0.25, 0)
    result, _ = train(course, QConfig(seed=0))
    assert result.optimal
    assert result.seconds < 10.0  # generous for a loaded CI machine; typically 0.5 s
    assert result.config["gamma"] == auto_gamma(course) > 0.99
    assert result.config["n_agents"] == int(GridMDP.from_course(course).free.sum()) // 96


@pytest.mark.parametrize("course", [
    spiral_course(21), spiral_course(30), maze_course(21, 0), maze_course(31, 1), maze_course(40, 2),
    room_course(24, 0), room_course(33, 1), room_course(40, 3), u_trap_course(21, 0), u_trap_course(40, 1),
], ids=lambda c: f"{c.rows}x{c.cols}-{len(c.obstacles)}")
def test_deceptive_courses_are_learned_optimally(course: Course) -> None:
    """Where the straight line to the destination crosses every wall, the optimistic start it gives
    is still only an upper bound: the learner finds the shortest path all the same."""
    for seed in range(2):
        result, _ = train(course, QConfig(seed=seed))
        assert result.optimal, (seed, result.path and len(result.path) - 1, result.bfs_length)


@given(size=st.integers(3, 30), density=st.floats(0.0, 0.4), course_seed=st.integers(0, 10_000),
       gamma=st.sampled_from([0.9, 0.99, 1.0]))
def test_the_straight_line_start_is_never_below_the_true_value(size: int, density: float,
                                                               course_seed: int, gamma: float) -> None:
    course = random_course(size, size, density, course_seed)
    mdp = GridMDP.from_course(course)
    start = mdp.straight_run_values(gamma)
    for cell, d in distances_from(course, course.destination).items():
        true = -float(d) if gamma == 1.0 else -(1 - gamma ** d) / (1 - gamma)
        assert start[mdp.index(cell)] >= np.float32(true) - 1e-4
    assert untried_margin(gamma, mdp.n_states) < 1e-2


def test_the_discount_keeps_the_far_corners_apart() -> None:
    assert auto_gamma(Course(rows=20, cols=20, source=(0, 0), destination=(19, 19))) == 0.99
    for side in (100, 256, 1024):
        course = Course(rows=side, cols=side, source=(0, 0), destination=(side - 1, side - 1))
        gamma = auto_gamma(course)
        assert gamma ** (2 * side) >= 0.1 - 1e-9  # 0.99 up to 50x50, then exactly 0.1
        assert gamma == 0.99 or gamma ** (2 * side) == pytest.approx(0.1)
        far = GridMDP.from_course(course).straight_run_values(gamma)
        assert far[0] != far[1]  # the two cells farthest from the destination are told apart


@pytest.mark.parametrize("make", [spiral_course, lambda n: maze_course(n, 7), lambda n: room_course(n, 7),
                                  lambda n: u_trap_course(n, 7)])
def test_deceptive_generators_make_solvable_courses_the_same_each_time(make: Any) -> None:
    for side in (9, 20, 33):
        course = make(side)
        assert course == make(side)
        assert shortest_length(course) is not None


@pytest.mark.parametrize("make", [room_course, u_trap_course])
def test_the_scattered_obstacles_refuse_a_density_out_of_range(make: Any) -> None:
    with pytest.raises(CourseError, match=r"density must be between 0 and 0\.9, got 1\.5"):
        make(12, 0, density=1.5)


@pytest.mark.parametrize("seed", range(6))
def test_the_u_shaped_dead_end_is_left_against_the_manhattan_distance(seed: int) -> None:
    """Every way out of the U first goes away from the destination, by the U's whole depth."""
    side = 24
    lo, hi = side // 4, side - 1 - side // 4
    course = u_trap_course(side, seed)
    path = shortest_path(course)
    assert path is not None and course.destination == (side - 1, side - 1)

    def manhattan(cell: tuple[int, int]) -> int:
        return abs(cell[0] - course.destination[0]) + abs(cell[1] - course.destination[1])

    assert max(map(manhattan, path)) - manhattan(course.source) >= hi - lo
    assert len(path) - 1 >= manhattan(course.source) + 2 * (hi - lo)


def test_the_spiral_is_one_corridor_and_the_room_has_one_door() -> None:
    spiral = spiral_course(21)
    free = 21 * 21 - len(spiral.obstacles)
    assert shortest_length(spiral) == free - 1  # every free cell is on the only path
    room = room_course(24, 0)
    lo, hi = 24 // 4, 24 - 1 - 24 // 4
    ring = {(r, c) for r in range(lo, hi + 1) for c in range(lo, hi + 1) if r in (lo, hi) or c in (lo, hi)}
    doors = ring - room.obstacles
    assert len(doors) == 1
    shut = Course(rows=24, cols=24, source=room.source, destination=room.destination,
                  obstacles=room.obstacles | doors)
    assert shortest_length(shut) is None


def test_equally_short_ways_on_keep_the_direction_so_open_floors_get_few_turns() -> None:
    """On an open floor every shortest path is as short as any other; the walk keeps its direction
    where moves tie, so the robot turns once, not at every cell of a staircase."""
    from gridcourier.grid import Course, cells_to_directions
    from gridcourier.rl import qlearning

    for size in (10, 30):
        course = Course(rows=size, cols=size, source=(0, 0), destination=(size - 1, size - 1))
        result, model = qlearning.train(course, qlearning.QConfig(seed=1))
        assert result.path is not None and result.optimal
        moves = cells_to_directions(result.path)
        assert sum(a != b for a, b in itertools.pairwise(moves)) == 1
        assert model.greedy_path() == result.path  # the saved model walks the same way
