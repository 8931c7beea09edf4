"""Deep Q-learning (DQN): replay buffer, a main and a target network synced every n updates.

This is the only module of :mod:`rl` that imports torch, and it does so when first used, so
``import rl`` stays light and a machine without torch can still train tabular Q-learning.

Read it top to bottom:

1. ``n_envs`` copies of the course are stepped together (numpy tables from :mod:`rl.env`). Each
   acts epsilon-greedily on the main network; epsilon falls linearly over ``epsilon_decay_steps``.
   Half the episodes start on a random free cell (exploring starts), so the buffer covers the grid.
2. Every transition goes into a ring buffer of ``buffer_size``.
3. After each batch of env steps, ``updates_per_step`` gradient steps each sample ``batch_size``
   transitions (by default twice the course's (cell, move) pairs, between 512 and 4,096) and
   move the main network towards ``r + gamma * Q_target(s', argmax_a' Q(s', a'))``
   (double DQN; no bootstrap at the destination). The reward the network sees is shaped by a
   potential of the Manhattan distance to the destination (:meth:`GridMDP.shaping`, after Ng,
   Harada and Russell 1999): it cannot change which policy is optimal, never looks at an obstacle,
   and leaves the network only the detours around obstacles to learn.
4. Every ``target_sync_every`` updates the target network is copied from the main one (the
   paper's design). Each sync lets the destination's value travel about one move further back.
5. Every ``check_every`` updates the greedy path from the source is rolled out; the stop rule of
   :mod:`rl.training` ends training once its length holds for ``patience`` checks and for
   ``hold_syncs_per_move`` syncs per move of it.

The network. The state is the cell's index, fed as a one-hot vector of ``rows * cols`` inputs,
written as an ``Embedding`` (exactly a linear layer applied to a one-hot vector, without building
the vector). The course is fixed during a run, so the obstacle layout need not be an input.

- Default (``hidden`` 0): one linear layer from the one-hot cell to its 4 Q-values, starting at
  0. The shaped values are never above 0, so the start is optimistic: a move never tried looks
  best until it has been tried, which is exploration that a misleading potential cannot steer.
  It is trained by plain SGD on the squared error, averaged per (cell, move) within a batch, so
  each sampled (cell, move) moves ``lr`` of the way to its target: a large error is corrected in
  proportion, not at Adam's or the Huber loss's fixed pace, and one sync is one step of value
  iteration over what the buffer holds.
- ``hidden`` > 0: one-hot -> ``layers`` hidden layers of ``hidden`` units (ReLU) -> 4, trained by
  Adam on the Huber loss (the design of the first sessions; lr 1e-2, batch 512, a target sync
  and a stop-rule check every 50 updates suited it). Its shared output layer is what failed on
  long courses: every update moves every cell's values, and beyond about 20 moves from the
  destination the greedy actions were no better than chance (a 21x21 spiral found no path in 2
  million steps). On a one-hot input a hidden layer generalises nothing between cells, so the
  linear network loses nothing by dropping it.
"""

from __future__ import annotations

import io
import json
import os
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gridcourier.errors import ConfigError, MissingDependencyError, ModelError
from gridcourier.fileio import atomic_write_bytes
from gridcourier.grid import Cell, Course
from gridcourier.rl.course import MAX_COURSE_BYTES
from gridcourier.rl.env import GridMDP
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

if TYPE_CHECKING:
    import torch

ALGO = "dqn"


def _torch() -> Any:
    """Import torch on first use, with a plain message when it is missing."""
    try:
        import torch
    except ImportError as exc:
        raise MissingDependencyError(
            "DQN needs torch, which is not installed (pip install 'gridcourier[dqn]')"
        ) from exc
    return torch


def torch_available() -> bool:
    """Whether torch can be imported here (without importing it twice)."""
    try:
        _torch()
    except MissingDependencyError:
        return False
    return True


@dataclass(frozen=True, kw_only=True)
class DQNConfig:
    """Hyperparameters of DQN."""

    hidden: int = 0
    """Width of each hidden layer; 0 (the default) is the linear network (see the module)."""
    layers: int = 1
    """Number of hidden layers when ``hidden`` > 0 (the first is the one-hot cell's embedding)."""
    lr: float = 0.0
    """Learning rate; 0 chooses by network: 0.5 for the linear network's SGD (the share of the way
    to its target each sampled (cell, move) goes), 1e-2 for the hidden layers' Adam."""
    gamma: float = 0.998
    """Discount factor. Any value below 1 keeps the shortest path optimal (every move costs the
    same); below 1 the values stay bounded on cells that have not yet felt the destination, and
    0.998 leaves a 2-move detour at 1,000 moves from the destination still 0.27 worse."""
    batch_size: int = 0
    """Transitions per gradient step; 0 means twice the course's (cell, move) pairs, between 512
    and 4,096, so that each sync can touch most of what the buffer holds."""
    buffer_size: int = 100_000
    """Capacity of the replay buffer, in transitions."""
    n_envs: int = 32
    """Episodes stepped side by side."""
    updates_per_step: int = 1
    """Gradient steps after each batch of ``n_envs`` env steps."""
    learning_starts: int = 1_000
    """Env steps collected before the first gradient step."""
    target_sync_every: int = 5
    """Gradient steps between copies of the main network into the target network."""
    epsilon_start: float = 1.0
    """Probability of a random action at the start."""
    epsilon_end: float = 0.05
    """Probability of a random action after the decay."""
    epsilon_decay_steps: int = 20_000
    """Env steps over which epsilon falls linearly."""
    random_start_fraction: float = 0.5
    """Share of episodes that start on a random free cell instead of the source."""
    max_episode_steps: int = 0
    """Moves before an episode is cut off; 0 means twice rows + cols. Short episodes matter: a
    policy that bumps a wall would otherwise flood the buffer with one transition."""
    check_every: int = 10
    """Gradient steps between stop-rule checks."""
    patience: int = 20
    """Checks in a row the greedy path length must hold to stop."""
    hold_syncs_per_move: float = 1.0
    """The greedy path's length must also have held for this many target syncs per move of it:
    the time the destination's value takes to travel the whole path once more, so a path whose
    far end has not yet felt a shorter way is not taken as settled."""
    max_steps: int = 3_000_000
    """Budget of env steps (all envs together)."""
    value_scale: float = 1.0
    """Rewards are divided by this inside the learner (greedy actions are unchanged); 0 means
    rows + cols, which keeps the outputs near 1 in size. Measured with the hidden-layer network:
    more robust on 20x20 at lr 3e-3, slower on 12x12, so off by default."""
    n_step: int = 1
    """Steps summed into each target (n-step returns): the destination's value travels n moves
    back per target sync instead of one."""
    double: bool = True
    """Double DQN: the main network picks the next action, the target network values it."""
    shaping: bool = True
    """Potential-based reward shaping with the Manhattan distance to the destination (never BFS;
    :meth:`GridMDP.shaping`): the optimal policy is unchanged, and the values left to fit are flat
    in open areas, so the network needs far fewer updates."""
    threads: int = 1
    """Torch CPU threads during training (restored afterwards); 1 is fastest for these small
    networks on few cores, 0 keeps torch's default."""
    device: str = "auto"
    """``cpu``, ``cuda`` or ``auto`` (CUDA when available, else CPU)."""
    seed: int = 0
    """Seed of numpy and torch random choices."""

    def __post_init__(self) -> None:
        if self.value_scale < 0:
            raise ConfigError(f"dqn value_scale must be 0 or more, got {self.value_scale!r}")
        positive = ("layers", "n_step", "buffer_size", "n_envs",
                    "updates_per_step", "target_sync_every", "epsilon_decay_steps", "check_every", "patience",
                    "max_steps")
        for name in positive:
            if getattr(self, name) < 1:
                raise ConfigError(f"dqn {name} must be at least 1, got {getattr(self, name)!r}")
        ranges = {
            "hidden": self.hidden >= 0,
            "lr": 0.0 <= self.lr <= 1.0,
            "gamma": 0.0 < self.gamma <= 1.0,
            "epsilon_start": 0.0 <= self.epsilon_start <= 1.0,
            "epsilon_end": 0.0 <= self.epsilon_end <= 1.0,
            "random_start_fraction": 0.0 <= self.random_start_fraction <= 1.0,
            "learning_starts": self.learning_starts >= 0,
            "batch_size": self.batch_size >= 0,
            "hold_syncs_per_move": self.hold_syncs_per_move >= 0,
            "threads": self.threads >= 0,
            "max_episode_steps": self.max_episode_steps >= 0,
            "device": self.device in ("auto", "cpu", "cuda"),
        }
        for name, ok in ranges.items():
            if not ok:
                raise ConfigError(f"dqn {name} is out of range: {getattr(self, name)!r}")


def _sample_n_step(rng: np.random.Generator, batch: int, pos: int, size: int, cap: int, k: int,
                   n: int, discounts: np.ndarray, buf_r: np.ndarray, buf_s2: np.ndarray,
                   buf_term: np.ndarray, buf_done: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sample transitions and build their n-step returns from the buffer.

    The ``k`` environments write side by side, so an environment's next transition sits ``k``
    slots later. Returns (indices, summed discounted rewards, bootstrap states, bootstrap factors).
    Only transitions with ``n - 1`` successors already written are drawn.
    """
    oldest = (pos - size) % cap
    usable = max(1, size - (n - 1) * k)
    j = (oldest + rng.integers(usable, size=batch)) % cap
    ret = buf_r[j].astype(np.float32)
    s_next = buf_s2[j].copy()
    boot = np.where(buf_term[j], 0.0, discounts[1]).astype(np.float32)
    alive = ~buf_done[j]
    for i in range(1, n):
        jj = (j + i * k) % cap
        ret += np.where(alive, discounts[i] * buf_r[jj], 0.0).astype(np.float32)
        s_next = np.where(alive, buf_s2[jj], s_next)
        boot = np.where(alive, np.where(buf_term[jj], 0.0, discounts[i + 1]), boot).astype(np.float32)
        alive &= ~buf_done[jj]
    return j, ret, s_next, boot


def _build_network(n_states: int, hidden: int, layers: int) -> torch.nn.Module:
    """The Q-network: one-hot cell (as an embedding) -> ``layers`` x hidden (ReLU) -> 4; with
    ``hidden`` 0, one linear layer from the one-hot cell to its 4 Q-values, starting at zero."""
    nn = _torch().nn
    if hidden == 0:
        linear = nn.Embedding(n_states, 4)
        nn.init.zeros_(linear.weight)
        return linear
    modules: list[Any] = [nn.Embedding(n_states, hidden), nn.ReLU()]
    for _ in range(layers - 1):
        modules += [nn.Linear(hidden, hidden), nn.ReLU()]
    modules.append(nn.Linear(hidden, 4))
    return nn.Sequential(*modules)


def _resolve_device(name: str) -> str:
    torch = _torch()
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("dqn device is 'cuda' but no CUDA device is available")
    return name


@dataclass
class DQNModel:
    """A trained Q-network with the course and config it was trained for."""

    course: Course
    config: DQNConfig
    network: Any

    def q_values(self) -> np.ndarray:
        """Q-values of every state, (rows * cols, 4)."""
        torch = _torch()
        n = self.course.rows * self.course.cols
        param = next(self.network.parameters())
        with torch.no_grad():
            out = self.network(torch.arange(n, device=param.device))
        return np.asarray(out.float().cpu().numpy())

    def greedy_path(self) -> list[Cell] | None:
        """The path the greedy policy walks from the source, None if it does not arrive."""
        if self.course.source == self.course.destination:
            return [self.course.source]
        return GridMDP.from_course(self.course).greedy_path(self.q_values().argmax(axis=1))

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the weights with their course and config to one file atomically."""
        torch = _torch()
        meta = {"format": "gridcourier-dqn", "version": 1, "course": self.course.to_dict(),
                "config": asdict(self.config)}
        state = {k: v.detach().cpu() for k, v in self.network.state_dict().items()}
        buf = io.BytesIO()
        torch.save({"meta": json.dumps(meta), "state_dict": state}, buf)
        atomic_write_bytes(path, buf.getvalue())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> DQNModel:
        """Read a model written by :meth:`save` (tensors only; no code is unpickled)."""
        torch = _torch()
        p = Path(path)
        try:
            blob = torch.load(p, map_location="cpu", weights_only=True)
            meta = load_json(blob["meta"], "model metadata", max_bytes=MAX_COURSE_BYTES, max_depth=8,
                             error=ModelError)
            state = blob["state_dict"]
        except FileNotFoundError as exc:
            raise ModelError(f"model file {str(p)!r} does not exist") from exc
        except Exception as exc:  # torch raises many types for a corrupt file
            raise ModelError(f"model file {str(p)!r} is not a gridcourier DQN model: {exc}") from exc
        if not isinstance(meta, dict) or meta.get("format") != "gridcourier-dqn":
            raise ModelError(f"model file {str(p)!r} is not a gridcourier DQN model")
        course = Course.from_dict(meta.get("course"))
        known = {f.name for f in fields(DQNConfig)}
        config = DQNConfig(**{k: v for k, v in meta.get("config", {}).items() if k in known})
        network = _build_network(course.rows * course.cols, config.hidden, config.layers)
        try:
            network.load_state_dict(state)
        except RuntimeError as exc:
            raise ModelError(f"model file {str(p)!r} does not fit its course: {exc}") from exc
        network.eval()
        return cls(course, config, network)


def train(
    course: Course,
    config: DQNConfig | None = None,
    *,
    on_progress: ProgressCallback | None = None,
    cancel: Cancel | None = None,
) -> tuple[TrainResult, DQNModel]:
    """Learn a path for ``course`` with DQN; stop by the stop rule, the step budget or ``cancel``."""
    torch = _torch()
    cfg = config or DQNConfig()
    previous_threads = torch.get_num_threads()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    try:
        return _train(torch, course, cfg, on_progress, cancel)
    finally:
        torch.set_num_threads(previous_threads)


def _train(torch: Any, course: Course, cfg: DQNConfig, on_progress: ProgressCallback | None,
           cancel: Cancel | None) -> tuple[TrainResult, DQNModel]:
    device = _resolve_device(cfg.device)
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    mdp = GridMDP.from_course(course)
    n_states = mdp.n_states
    main = _build_network(n_states, cfg.hidden, cfg.layers).to(device)
    target = _build_network(n_states, cfg.hidden, cfg.layers).to(device)
    target.load_state_dict(main.state_dict())
    model = DQNModel(course, cfg, main)
    t0 = time.perf_counter()
    if course.source == course.destination:
        return finish(ALGO, course, [course.source], episodes=0, steps=0, seconds=0.0,
                      converged=True, cancelled=False, curve=[], config=asdict(cfg)), model

    linear = cfg.hidden == 0
    if linear:
        optimizer = torch.optim.SGD(main.parameters(), lr=cfg.lr or 0.5)
    else:
        optimizer = torch.optim.Adam(main.parameters(), lr=cfg.lr or 1e-2, fused=True)
    k = cfg.n_envs
    max_len = cfg.max_episode_steps or 2 * (course.rows + course.cols)
    starts = mdp.free_states()
    batch = cfg.batch_size or min(4096, max(512, 2 * 4 * len(starts)))
    source = mdp.source
    next_flat = mdp.next_state.ravel()
    scale = cfg.value_scale or float(course.rows + course.cols)
    reward_flat = mdp.reward.ravel() / scale
    if cfg.shaping:
        reward_flat = reward_flat + mdp.shaping(cfg.gamma).ravel() / scale
    terminal_flat = mdp.terminal.ravel()
    all_states = torch.arange(n_states, device=device)

    # Ring buffer: states are cell indices, so a transition is four numbers and a bootstrap factor.
    cap = cfg.buffer_size
    buf_s = np.zeros(cap, dtype=np.int64)
    buf_a = np.zeros(cap, dtype=np.int64)
    buf_r = np.zeros(cap, dtype=np.float32)
    buf_s2 = np.zeros(cap, dtype=np.int64)
    buf_term = np.zeros(cap, dtype=bool)
    buf_done = np.zeros(cap, dtype=bool)
    size = pos = 0
    n = cfg.n_step
    discounts = cfg.gamma ** np.arange(n + 1, dtype=np.float32)

    def new_starts(n: int) -> np.ndarray:
        spread = rng.random(n) < cfg.random_start_fraction
        return np.where(spread, starts[rng.integers(len(starts), size=n)], source)

    s = new_starts(k)
    ep_len = np.zeros(k, dtype=np.int64)
    ep_ret = np.zeros(k, dtype=np.float64)
    steps = episodes = updates = 0
    ret_sum, ret_count = 0.0, 0
    stop = StopRule(cfg.patience, span_per_move=cfg.hold_syncs_per_move * cfg.target_sync_every)
    curve: list[CurvePoint] = []
    converged = cancelled = False
    path: list[Cell] | None = None
    eps = cfg.epsilon_start
    slope = (cfg.epsilon_start - cfg.epsilon_end) / cfg.epsilon_decay_steps

    while steps < cfg.max_steps:
        # 1. act: epsilon-greedy on a greedy table of all states (one forward for every env).
        eps = max(cfg.epsilon_end, cfg.epsilon_start - slope * steps)
        with torch.no_grad():
            greedy = main(torch.as_tensor(s, device=device)).argmax(dim=1).cpu().numpy()
        a = np.where(rng.random(k) < eps, rng.integers(0, 4, size=k), greedy)
        sa = s * 4 + a
        s2 = next_flat[sa]
        r = reward_flat[sa]
        term = terminal_flat[sa]
        # 2. store
        idx = (pos + np.arange(k)) % cap
        buf_s[idx] = s
        buf_a[idx] = a
        buf_r[idx] = r
        buf_s2[idx] = s2
        buf_term[idx] = term
        buf_done[idx] = term | (ep_len + 1 >= max_len)
        pos = (pos + k) % cap
        size = min(size + k, cap)
        steps += k
        ep_len += 1
        ep_ret += r * scale
        done = term | (ep_len >= max_len)
        if done.any():
            ended = np.flatnonzero(done)
            episodes += len(ended)
            ret_sum += float(ep_ret[ended].sum())
            ret_count += len(ended)
            ep_len[ended] = 0
            ep_ret[ended] = 0.0
            s2 = s2.copy()
            s2[ended] = new_starts(len(ended))
        s = s2
        if steps < cfg.learning_starts:
            continue

        # 3. learn
        for _ in range(cfg.updates_per_step):
            j, ret, s_next, boot = _sample_n_step(rng, batch, pos, size, cap, k, n,
                                                  discounts, buf_r, buf_s2, buf_term, buf_done)
            b_s = torch.from_numpy(buf_s[j]).to(device)
            b_a = torch.from_numpy(buf_a[j]).to(device)
            b_s2 = torch.from_numpy(s_next).to(device)
            with torch.no_grad():
                q_next = target(b_s2)
                if cfg.double:
                    best = main(b_s2).argmax(dim=1, keepdim=True)
                    v_next = q_next.gather(1, best).squeeze(1)
                else:
                    v_next = q_next.max(dim=1).values
                y = torch.from_numpy(ret).to(device) + torch.from_numpy(boot).to(device) * v_next
            q = main(b_s).gather(1, b_a.unsqueeze(1)).squeeze(1)
            if linear:
                # Squared error averaged per (cell, move): its gradient on that (cell, move)'s
                # weight is the mean error of its samples, so SGD moves it lr of the way.
                key = b_s * 4 + b_a
                counts = torch.bincount(key, minlength=n_states * 4)[key]
                loss = (0.5 * (q - y) ** 2 / counts).sum()
            else:
                loss = torch.nn.functional.smooth_l1_loss(q, y)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            updates += 1
            # 4. sync the target network
            if updates % cfg.target_sync_every == 0:
                target.load_state_dict(main.state_dict())
            # 5. check the greedy path
            if updates % cfg.check_every == 0:
                with torch.no_grad():
                    table = main(all_states).argmax(dim=1).cpu().numpy()
                path = mdp.greedy_path(table)
                length = len(path) - 1 if path is not None else None
                mean_ret = ret_sum / ret_count if ret_count else None
                ret_sum, ret_count = 0.0, 0
                curve.append(CurvePoint(steps, episodes, mean_ret, length))
                if on_progress is not None:
                    on_progress(Progress(ALGO, episodes, steps, eps, mean_ret, length,
                                         time.perf_counter() - t0))
                if stop.update(length, clock=updates, cost=mdp.path_cost(path)):
                    converged = True
                elif cancel is not None and cancel.is_set():
                    cancelled = True
        if converged or cancelled:
            break

    main.eval()
    result = finish(ALGO, course, path, episodes=episodes, steps=steps,
                    seconds=time.perf_counter() - t0, converged=converged, cancelled=cancelled,
                    curve=curve, config=asdict(cfg))
    return result, model
