"""The baseline: tabular Q-learning as a tutorial writes it, in plain Python, one step at a time.

The same as ``rl.qlearning``: the course, the rewards (-1 a move, -2 a bump that stays put, the
destination ends the episode; see rl/env.py), the discount (gamma 0.99, ours' default) and the
stop rule (``rl.training.StopRule``: the greedy path's length holds for 3 checks in a row).

What differs, on purpose, since these are the tutorial's choices the benchmark measures against:
a dict of lists for Q updated one step at a time in plain Python, alpha 0.1 (ours 1, exact on a
deterministic course), a fixed epsilon 0.1 (ours decays from 0.1 to 0.01), every episode from
the source (ours starts half of them on a random free cell), no replay of stored transitions
(ours replays every one each sweep), episodes cut at 2 x rows x cols moves, and a check every 10
episodes (ours checks per sweep and also asks that the length held as many sweeps as it has moves).
"""

from __future__ import annotations

import random
import time

from gridcourier.grid import Cell, Course, step
from gridcourier.rl.training import StopRule


def train_baseline(course: Course, seed: int, *, alpha: float = 0.1, gamma: float = 0.99,
                   epsilon: float = 0.1, max_steps: int = 20_000_000,
                   check_every_episodes: int = 10, patience: int = 3) -> tuple[int | None, int, float]:
    """Train; return (greedy path length or None, env steps, seconds)."""
    rng = random.Random(seed)
    q: dict[Cell, list[float]] = {}
    t0 = time.perf_counter()
    steps = 0
    episodes = 0
    stop = StopRule(patience)
    max_len = 2 * course.rows * course.cols
    length: int | None = None
    while steps < max_steps:
        cell = course.source
        for _ in range(max_len):
            values = q.setdefault(cell, [0.0, 0.0, 0.0, 0.0])
            if rng.random() < epsilon:
                action = rng.randrange(4)
            else:
                best = max(values)
                action = rng.choice([a for a in range(4) if values[a] == best])
            nxt = step(cell, action)
            if course.is_free(nxt):
                reward = -1.0
            else:
                reward, nxt = -2.0, cell
            steps += 1
            done = nxt == course.destination
            future = 0.0 if done else max(q.setdefault(nxt, [0.0, 0.0, 0.0, 0.0]))
            values[action] += alpha * (reward + gamma * future - values[action])
            cell = nxt
            if done:
                break
        episodes += 1
        if episodes % check_every_episodes == 0:
            length = greedy_length(course, q)
            if stop.update(length):
                break
    return length, steps, time.perf_counter() - t0


def greedy_length(course: Course, q: dict[Cell, list[float]]) -> int | None:
    """Length of the greedy path from the source, None if it loops or bumps."""
    cell, seen = course.source, {course.source}
    while cell != course.destination:
        values = q.get(cell)
        if values is None:
            return None
        nxt = step(cell, values.index(max(values)))
        if not course.is_free(nxt) or nxt in seen:
            return None
        seen.add(nxt)
        cell = nxt
    return len(seen) - 1
