"""stable-baselines3's DQN on the same grid MDP (benchmark baseline only).

Two settings, both reported by ``bench_dqn.py``:

``matched`` (the headline): exactly what ``rl.dqn`` learns from. The same MDP (rewards, bumps,
exploring starts from a random free cell half the time, episodes cut at 2 x (rows + cols)), the
same potential-based shaping (``r + phi(s') - phi(s)``, ``phi = -Manhattan distance to the
destination``), the same discount (gamma 1) and the same stop rule with the same parameters (the
greedy path's length holds for 20 checks in a row, one check every 50 gradient steps: every 200
env steps for SB3, which takes a gradient step every 4 env steps; ours takes one per 32 env steps,
so in env steps the rule waits less for SB3 than for ours, which favours the baseline).

``plain`` (labelled as such): the first session's setting, SB3 tuned as its documentation
suggests on the unshaped reward, gamma 0.99, a check every 1,000 env steps with patience 5.

What differs from ours in both, on purpose: the implementation. SB3 steps one environment and
takes a gradient step every 4 env steps (64 transitions); ours steps 32 environments together and
takes one gradient step of 512 transitions per batch; SB3 syncs its target every 500 env steps,
ours every 50 gradient steps; SB3's MLP has two hidden layers of 64 on a one-hot input, ours an
embedding (the same thing as a one-hot first layer) and one hidden layer of 64.
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback

from gridcourier.grid import Course
from gridcourier.rl.env import GridMDP
from gridcourier.rl.training import StopRule


class GridEnv(gym.Env[np.ndarray, int]):
    """The course as a gymnasium environment with one-hot observations."""

    def __init__(self, course: Course, seed: int, random_start_fraction: float = 0.5, *,
                 shaping: bool = False) -> None:
        self.mdp = GridMDP.from_course(course)
        rows_i, cols_i = np.divmod(np.arange(self.mdp.n_states), course.cols)
        dr, dc = course.destination
        # rl.dqn's potential: phi = -(Manhattan distance to the destination), never BFS
        self.phi = -(np.abs(rows_i - dr) + np.abs(cols_i - dc)).astype(np.float64) if shaping else None
        self.n = self.mdp.n_states
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(self.n,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(4)
        self.starts = self.mdp.free_states()
        self.fraction = random_start_fraction
        self.max_len = 2 * (course.rows + course.cols)
        self.rng = np.random.default_rng(seed)
        self.state = self.mdp.source
        self.t = 0

    def _obs(self) -> np.ndarray:
        obs = np.zeros(self.n, dtype=np.float32)
        obs[self.state] = 1.0
        return obs

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        spread = self.rng.random() < self.fraction
        self.state = int(self.rng.choice(self.starts)) if spread else self.mdp.source
        self.t = 0
        return self._obs(), {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        s = self.state
        self.state = int(self.mdp.next_state[s, action])
        self.t += 1
        terminated = bool(self.mdp.terminal[s, action])
        reward = float(self.mdp.reward[s, action])
        if self.phi is not None:  # gamma 1: r + phi(s') - phi(s), as rl.dqn shapes it
            reward += float(self.phi[self.state] - self.phi[s])
        return self._obs(), reward, terminated, self.t >= self.max_len, {}


class StopOnStablePath(BaseCallback):
    """Every ``every`` steps roll out the greedy path; stop when its length holds (as rl.training)."""

    def __init__(self, mdp: GridMDP, every: int = 1000, patience: int = 5) -> None:
        super().__init__()
        self.mdp = mdp
        self.every = every
        self.rule = StopRule(patience)
        self.length: int | None = None
        self.eye = torch.eye(mdp.n_states)

    def _on_step(self) -> bool:
        if self.n_calls % self.every:
            return True
        with torch.no_grad():
            q = self.model.q_net(self.eye.to(self.model.device)).cpu().numpy()
        path = self.mdp.greedy_path(q.argmax(axis=1))
        self.length = len(path) - 1 if path is not None else None
        return not self.rule.update(self.length)


#: setting -> (shaping, gamma, env steps between stop-rule checks, patience)
SETTINGS = {"matched": (True, 1.0, 200, 20), "plain": (False, 0.99, 1_000, 5)}


def train_sb3(course: Course, seed: int, setting: str = "matched",
              max_steps: int = 300_000) -> tuple[int | None, int, float]:
    """Train SB3's DQN in ``setting``; return (greedy path length or None, env steps, seconds)."""
    shaping, gamma, every, patience = SETTINGS[setting]
    env = GridEnv(course, seed, shaping=shaping)
    model = DQN("MlpPolicy", env, learning_rate=1e-3, buffer_size=50_000, learning_starts=1000,
                batch_size=64, gamma=gamma, train_freq=4, target_update_interval=500,
                exploration_fraction=0.3, exploration_final_eps=0.05,
                policy_kwargs={"net_arch": [64, 64]}, seed=seed, device="cpu", verbose=0)
    callback = StopOnStablePath(env.mdp, every=every, patience=patience)
    t0 = time.perf_counter()
    model.learn(total_timesteps=max_steps, callback=callback)
    return callback.length, model.num_timesteps, time.perf_counter() - t0
