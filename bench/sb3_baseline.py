"""stable-baselines3's DQN on the same grid MDP, with the same stop rule (benchmark baseline only).

Observation: one-hot of the cell (the same encoding as rl.dqn). Rewards, bumps, exploring starts
and the episode cut-off are those of rl.dqn, so the comparison is between implementations.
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
from rl.env import GridMDP
from rl.training import StopRule


class GridEnv(gym.Env[np.ndarray, int]):
    """The course as a gymnasium environment with one-hot observations."""

    def __init__(self, course: Course, seed: int, random_start_fraction: float = 0.5) -> None:
        self.mdp = GridMDP.from_course(course)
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
        return self._obs(), float(self.mdp.reward[s, action]), terminated, self.t >= self.max_len, {}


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


def train_sb3(course: Course, seed: int, max_steps: int = 300_000) -> tuple[int | None, int, float]:
    """Train SB3's DQN; return (greedy path length or None, env steps, seconds)."""
    env = GridEnv(course, seed)
    model = DQN("MlpPolicy", env, learning_rate=1e-3, buffer_size=50_000, learning_starts=1000,
                batch_size=64, gamma=0.99, train_freq=4, target_update_interval=500,
                exploration_fraction=0.3, exploration_final_eps=0.05,
                policy_kwargs={"net_arch": [64, 64]}, seed=seed, device="cpu", verbose=0)
    callback = StopOnStablePath(env.mdp)
    t0 = time.perf_counter()
    model.learn(total_timesteps=max_steps, callback=callback)
    return callback.length, model.num_timesteps, time.perf_counter() - t0
