"""Tabular Q-learning with epsilon-greedy exploration, many agents stepped together in numpy.

The update is the paper's Bellman rule::

    Q[s, a] <- Q[s, a] + alpha * (r + gamma * max_a' Q[s', a'] - Q[s, a])     (no bootstrap at the goal)

What makes it fast is doing it for ``n_agents`` independent episodes at once: each iteration is a
dozen numpy operations over arrays of ``n_agents``, so the Python overhead is paid once for all of
them. Agents that land on the same (state, action) in one iteration compute the same target (the
course is deterministic), so their writes agree.

Every transition taken is stored and replayed through the same update, which carries the
destination's value one move further back each iteration. Replaying all of them means a sweep of
the whole table per iteration, and that is what made large courses slow (22 s at 256x256);
:class:`Replay` replays only the transitions whose target can have changed, with the same table
as a result, so the work per iteration follows the frontier rather than the course.

Values start at 0, above every true value (all rewards are negative, see :mod:`rl.env`), plus a
tiny random offset that breaks ties differently in each state. With ``alpha = 1`` (exact on a
deterministic course) this is optimistic exploration: an agent tries what it has not yet tried.
"""

from __future__ import annotations

import io
import json
import os
import time
import zipfile
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from gridcourier.errors import ConfigError, ModelError
from gridcourier.fileio import atomic_write_bytes
from gridcourier.grid import Cell, Course
from gridcourier.rl.course import MAX_COURSE_BYTES
from gridcourier.rl.env import STEP_REWARD, GridMDP
from gridcourier.rl.training import (
    Cancel,
    CurvePoint,
    Progress,
    ProgressCallback,
    StopRule,
    TrainResult,
    finish,
)
from gridcourier.untrusted import load_json

ALGO = "q"

#: The values :attr:`QConfig.optimism` takes.
OPTIMISM = ("distance", "zero")


def auto_gamma(course: Course) -> float:
    """The discount for ``course`` when none is given: 0.99, or ``0.1 ** (1 / (rows + cols))`` where
    that is closer to 1 (past 50x50); 1 on a course with clearance (:mod:`rl.clearance`).

    Values are float32, and a discounted value ``-(1 - gamma**d) / (1 - gamma)`` tells a cell ``d``
    moves out from one ``d + 1`` out only while ``gamma**d`` stays well above float32's resolution
    at that value: at 0.99 cells 2,000 moves out are all -100 (0.99**2000 = 2e-9). This keeps
    ``gamma**(rows + cols)`` at 0.1, a thousand times float32's resolution, so a course's far
    corners stay apart; no closer to 1 than that, since values nearer 1 take longer to settle.
    """
    if course.frame is not None and course.frame.clearance_m:
        # costs that differ from move to move: a discount would weigh a route's first moves over
        # its last and learn another route than the cheapest (undiscounted, a value is minus the
        # cost to go, a float32 sum of a few thousand moves: well within its resolution)
        return 1.0
    return max(0.99, 0.1 ** (1.0 / (course.rows + course.cols)))


def untried_margin(gamma: float, n_states: int) -> np.float32:
    """How far below the straight-line bound an untried move starts: 16 float32 steps at the
    largest value there can be. A move that is tried and leads on to the destination in a straight
    line is worth the bound exactly, so on a tie the greedy path takes it over an untried one
    (which exploring agents still prefer, see ``train``); so small that no shorter way is missed
    while the values of the course's cells are far enough apart for float32 to tell (see
    :func:`auto_gamma`)."""
    largest = 2.0 * n_states if gamma == 1.0 else 2.0 / (1.0 - gamma)
    return np.float32(16 * np.spacing(np.float32(largest)))


@dataclass(frozen=True, kw_only=True)
class QConfig:
    """Hyperparameters of tabular Q-learning."""

    alpha: float = 1.0
    """Learning rate; 1 is exact on a deterministic course."""
    gamma: float = 0.0
    """Discount factor; 0 means :func:`auto_gamma` (0.99 up to 50x50, closer to 1 beyond; 1 on a
    course with clearance)."""
    epsilon_start: float = 0.1
    """Probability of a random action at the start."""
    epsilon_end: float = 0.01
    """Probability of a random action after the decay."""
    epsilon_decay_steps: int = 50_000
    """Environment steps over which epsilon falls linearly from start to end."""
    n_agents: int = 0
    """Episodes run side by side; 0 means one per 96 free cells, at least 256."""
    optimism: str = "distance"
    """Where the values start: ``distance``, at the return of a straight run to the destination
    as if there were no obstacles (an upper bound of the true value); ``zero``, at 0."""
    random_start_fraction: float = 0.5
    """Share of episodes that start on a random free cell instead of the source (exploring starts)."""
    max_episode_steps: int = 0
    """Moves before an episode is cut off; 0 means twice the number of cells."""
    check_every: int = 0
    """Iterations (each moves every agent once and replays once) between stop-rule checks;
    0 means a quarter of rows + cols, at least 4."""
    patience: int = 3
    """Checks in a row the greedy path length must hold to stop."""
    max_steps: int = 0
    """Budget of environment steps (all agents together); 0 means 100 per cell, at least 50 million."""
    seed: int = 0
    """Seed of every random choice."""

    def __post_init__(self) -> None:
        checks = {
            "alpha": 0.0 < self.alpha <= 1.0,
            "gamma": 0.0 <= self.gamma <= 1.0,
            "epsilon_start": 0.0 <= self.epsilon_start <= 1.0,
            "epsilon_end": 0.0 <= self.epsilon_end <= 1.0,
            "epsilon_decay_steps": self.epsilon_decay_steps >= 1,
            "n_agents": 0 <= self.n_agents <= 65_536,
            "optimism": self.optimism in OPTIMISM,
            "random_start_fraction": 0.0 <= self.random_start_fraction <= 1.0,
            "max_episode_steps": self.max_episode_steps >= 0,
            "check_every": self.check_every >= 0,
            "patience": self.patience >= 1,
            "max_steps": self.max_steps >= 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ConfigError(f"q-learning {name} is out of range: {getattr(self, name)!r}")


@dataclass(frozen=True)
class QModel:
    """A learned Q table for one course."""

    course: Course
    q: np.ndarray
    """float32 (rows * cols, 4)."""

    def greedy_path(self) -> list[Cell] | None:
        """The path the greedy policy walks from the source, None if it does not arrive."""
        if self.course.source == self.course.destination:
            return [self.course.source]
        return GridMDP.from_course(self.course).straightest_path(self.q)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the table and its course to an ``.npz`` file atomically."""
        buf = io.BytesIO()
        meta = {"format": "gridcourier-q", "version": 1, "course": self.course.to_dict()}
        np.savez_compressed(buf, q=self.q, meta=np.array(json.dumps(meta)))
        atomic_write_bytes(path, buf.getvalue())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> QModel:
        """Read a table written by :meth:`save`, checking it matches its course."""
        p = Path(path)
        try:
            with np.load(p, allow_pickle=False) as data:
                q = np.asarray(data["q"], dtype=np.float32)
                meta = load_json(str(data["meta"]), "model metadata", max_bytes=MAX_COURSE_BYTES,
                                 max_depth=8, error=ModelError)
        except FileNotFoundError as exc:
            raise ModelError(f"model file {str(p)!r} does not exist") from exc
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            raise ModelError(f"model file {str(p)!r} is not a gridcourier Q model: {exc}") from exc
        if not isinstance(meta, dict) or meta.get("format") != "gridcourier-q":
            raise ModelError(f"model file {str(p)!r} is not a gridcourier Q model")
        course = Course.from_dict(meta.get("course"))
        if q.shape != (course.rows * course.cols, 4):
            raise ModelError(f"model file {str(p)!r} has a table of shape {q.shape} for a "
                             f"{course.rows}x{course.cols} course")
        return cls(course, q)


class Replay:
    """The Bellman update replayed over every stored transition, doing only the work that changes.

    A stored transition is one some agent has taken (the course is deterministic, so storing it
    once is storing it). Replaying all of them each iteration, as a full sweep, carries the
    destination's value one move further back per iteration, but it costs the whole table every
    time, and on a large course almost none of it changes. The result of a sweep differs from the
    previous one only at

    - the transitions taken for the first time, and
    - the stored transitions into a state whose value ``max_a Q`` changed in the last sweep
      (their target ``r + gamma * V(s')`` moved with it),

    plus, with ``alpha < 1``, the transitions still short of their target. Exactly those are
    replayed: with ``alpha = 1`` the table after each iteration is the full sweep's, bit for bit;
    the work per iteration is the size of the frontier, not of the course.
    """

    def __init__(self, mdp: GridMDP, q: np.ndarray, gamma: float, alpha: float) -> None:
        self.mdp = mdp
        self.q = q
        self.q_flat = q.ravel()
        self.alpha = alpha
        self.next_flat = mdp.next_state.ravel()
        self.reward_flat = mdp.reward.ravel()
        self.terminal_flat = mdp.terminal.ravel()
        self.bootstrap_flat = (gamma * ~mdp.terminal).astype(np.float32).ravel()
        self.seen_flat = np.zeros(q.size, dtype=bool)
        self.value = q.max(axis=1)
        self.into = _predecessors(self.next_flat, mdp.n_states)
        self._changed = np.empty(0, dtype=np.int64)  # states whose value changed last iteration
        self._short = np.empty(0, dtype=np.int64)  # transitions short of their target (alpha < 1)
        self._slot = np.zeros(mdp.n_states, dtype=np.int64)

    def _distinct(self, states: np.ndarray) -> np.ndarray:
        """``states`` without repeats, in linear time (a scatter and a gather, no sort)."""
        order = np.arange(states.size)
        self._slot[states] = order
        return states[self._slot[states] == order]

    def step(self, taken: np.ndarray) -> None:
        """Store the transitions ``taken`` (flat ``s * 4 + a``) and replay what changed."""
        new = taken[~self.seen_flat[taken]]
        self.seen_flat[new] = True
        into = self.into[self._changed].ravel()
        into = into[into >= 0]
        parts = [new, into[self.seen_flat[into]]]
        if self._short.size:
            parts.append(self._short)
        # repeats (two agents on one transition, one both new and downstream of a change) are
        # harmless: every copy gets the same value from the same old table
        sa = np.concatenate(parts)
        if not sa.size:
            self._changed = sa
            return
        target = self.reward_flat[sa] + self.bootstrap_flat[sa] * self.value[self.next_flat[sa]]
        if self.alpha == 1.0:
            self.q_flat[sa] = target
        else:
            updated = self.q_flat[sa] + np.float32(self.alpha) * (target - self.q_flat[sa])
            self.q_flat[sa] = updated
            self._short = sa[np.abs(target - updated) > 1e-6]
        states = self._distinct(sa >> 2)
        rows = self.q[states]
        value = np.maximum(np.maximum(rows[:, 0], rows[:, 1]), np.maximum(rows[:, 2], rows[:, 3]))
        moved = value != self.value[states]
        self._changed = states[moved]
        self.value[self._changed] = value[moved]

    def greedy_path(self) -> list[Cell] | None:
        """The path the greedy policy walks from the source (ties kept straight:
        :meth:`GridMDP.straightest_path`), None if it does not arrive."""
        return self.mdp.straightest_path(self.q)


def _predecessors(next_flat: np.ndarray, n_states: int) -> np.ndarray:
    """``into[s']``: the flat transitions ``s * 4 + a`` that lead to ``s'``, padded with -1.

    On a grid a state is entered from at most its four neighbours and by at most four bumps of
    its own, so eight columns hold every state's."""
    order = np.argsort(next_flat, kind="stable")
    counts = np.bincount(next_flat, minlength=n_states)
    width = int(counts.max()) if counts.size else 1
    first = np.concatenate(([0], np.cumsum(counts)[:-1]))
    rank = np.arange(next_flat.size) - np.repeat(first, counts)
    into = np.full((n_states, width), -1, dtype=np.int64)
    into[next_flat[order], rank] = order
    return into


def train(
    course: Course,
    config: QConfig | None = None,
    *,
    on_progress: ProgressCallback | None = None,
    cancel: Cancel | None = None,
) -> tuple[TrainResult, QModel]:
    """Learn a path for ``course``; stop by the stop rule, the step budget or ``cancel``."""
    cfg = config or QConfig()
    mdp = GridMDP.from_course(course)
    rng = np.random.default_rng(cfg.seed)
    n_states = mdp.n_states
    gamma = cfg.gamma or auto_gamma(course)
    k = cfg.n_agents or max(256, int(mdp.free.sum()) // 96)
    max_steps = cfg.max_steps or max(50_000_000, 100 * n_states)
    used = asdict(replace(cfg, gamma=gamma, n_agents=k, max_steps=max_steps))  # what "0" stood for
    if cfg.optimism == "distance":
        q = np.repeat(mdp.straight_run_values(gamma)[:, None] - untried_margin(gamma, n_states), 4, axis=1)
    else:
        q = rng.uniform(0.0, 1e-4, size=(n_states, 4)).astype(np.float32)
    q[mdp.destination] = 0.0
    t0 = time.perf_counter()
    if course.source == course.destination:
        result = finish(ALGO, course, [course.source], episodes=0, steps=0, seconds=0.0,
                        converged=True, cancelled=False, curve=[], config=used)
        return result, QModel(course, q)

    max_len = cfg.max_episode_steps or 2 * n_states
    check_every = cfg.check_every or max(4, (course.rows + course.cols) // 4)
    starts = mdp.free_states()
    source = mdp.source
    replay = Replay(mdp, q, gamma, cfg.alpha)
    seen = replay.seen_flat.reshape(n_states, 4)
    untried_bonus = np.float32(-STEP_REWARD)
    agents = np.arange(k)
    stop = StopRule(cfg.patience, span_per_move=1.0)
    curve: list[CurvePoint] = []

    def new_starts(n: int) -> np.ndarray:
        spread = rng.random(n) < cfg.random_start_fraction
        return np.where(spread, starts[rng.integers(len(starts), size=n)], source)

    s = new_starts(k)
    ep_len = np.zeros(k, dtype=np.int64)
    ep_ret = np.zeros(k, dtype=np.float64)
    steps = episodes = sweeps = 0
    ret_sum, ret_count = 0.0, 0
    converged = cancelled = False
    path: list[Cell] | None = None
    decay = (cfg.epsilon_start - cfg.epsilon_end) / cfg.epsilon_decay_steps
    eps = cfg.epsilon_start

    while steps < max_steps:
        eps = max(cfg.epsilon_end, cfg.epsilon_start - decay * steps)
        # Draw the exploration choices for a whole block of iterations at once.
        explore = rng.random((check_every, k)) < eps
        random_a = rng.integers(0, 4, size=(check_every, k))
        for i in range(check_every):
            # greedy, with a move never tried ahead of a tried one worth up to a step more: with
            # values that start at the straight-line bound, a tried move and an untried one are
            # often level, and the untried one is what there is to learn from
            scores = q[s] + untried_bonus * ~seen[s]
            scores += rng.random((k, 4), dtype=np.float32) * np.float32(1e-3)  # ties at random
            a = scores.argmax(axis=1)
            np.copyto(a, random_a[i], where=explore[i])
            sa = s * 4 + a
            s2 = replay.next_flat[sa]
            ep_len += 1
            ep_ret += replay.reward_flat[sa]
            replay.step(sa)
            done = replay.terminal_flat[sa] | (ep_len >= max_len)
            if done.any():
                idx = agents[done]
                episodes += len(idx)
                ret_sum += float(ep_ret[idx].sum())
                ret_count += len(idx)
                ep_len[idx] = 0
                ep_ret[idx] = 0.0
                s2[idx] = new_starts(len(idx))
            s = s2
        steps += check_every * k
        sweeps += check_every

        path = replay.mdp.argmax_path(replay.q)  # the stop rule needs its length (and cost) only
        length = len(path) - 1 if path is not None else None
        mean_ret = ret_sum / ret_count if ret_count else None
        ret_sum, ret_count = 0.0, 0
        curve.append(CurvePoint(steps, episodes, mean_ret, length))
        if on_progress is not None:
            on_progress(Progress(ALGO, episodes, steps, eps, mean_ret, length,
                                 time.perf_counter() - t0))
        if stop.update(length, clock=sweeps, cost=replay.mdp.path_cost(path)):
            converged = True
            break
        if cancel is not None and cancel.is_set():
            cancelled = True
            break

    path = replay.greedy_path()  # as long, with the ties kept straight
    result = finish(ALGO, course, path, episodes=episodes, steps=steps,
                    seconds=time.perf_counter() - t0, converged=converged, cancelled=cancelled,
                    curve=curve, config=used)
    return result, QModel(course, q)
