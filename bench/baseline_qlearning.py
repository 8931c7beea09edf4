"""The baseline: tabular Q-learning as a tutorial writes it, in plain Python, one step at a time.

Same course, same rewards (see rl/env.py) and the same stop rule as rl.qlearning, so the ratio
measures the implementation and the update schedule, not a different problem. Tutorial choices:
a dict of lists for Q, fixed epsilon 0.1, alpha 0.1, gamma 0.99, every episode from the source.
"""

from __future__ import annotations

import random
import time

from gridcourier.grid import Cell, Course, step
from rl.training import StopRule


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
