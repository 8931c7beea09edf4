"""stable-baselines3's DQN on the same grid MDP (benchmark baseline only).

Two settings, both reported by ``bench_dqn.py``:

``matched`` (the headline): exactly what ``rl.dqn`` learns from. The same MDP (rewards, bumps,
exploring starts from a random free cell half the time, episodes cut at 2 x (rows + cols)), the
same potential-based shaping (``r + gamma * phi(s') - phi(s)`` with rl.dqn's potential of the
Manhattan distance, ``GridMDP.shaping``), the same discount (``DQNConfig().gamma``) and the same
stop rule with the same parameters (the
greedy path's length holds for 20 checks in a row, one check every 10 gradient steps: every 40
env steps for SB3, which takes a gradient step every 4 env steps; ours takes one per 32 env steps,
so in env steps the rule waits less for SB3 than for ours, which favours the baseline; and the
length must have held for 5 gradient steps per move of the path, our target sync interval: SB3
syncs every 125 of its gradient steps, so its values travel slower than the rule waits for,
which again favours the baseline).

``plain`` (labelled as such): the first session's setting, SB3 tuned as its documentation
suggests on the unshaped reward, gamma 0.99, a check every 1,000 env steps with patience 5.

What differs from ours in both, on purpose: the implementation. SB3 steps one environment and
takes a gradient step every 4 env steps (64 transitions, Adam, Huber loss); ours steps 32
environments together and takes one gradient step of 4,096 transitions per batch; SB3 syncs its
target every 500 env steps, ours every 5 gradient steps. SB3's network is its default MLP, two
hidden layers of 64 on the one-hot input, or with ``net="linear"`` the same linear layer on the
one-hot input as ours (SB3 keeps its optimiser, loss and initialisation).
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
from gridcourier.rl.dqn import DQNConfig
from gridcourier.rl.env import GridMDP
from gridcourier.rl.training import StopRule


class GridEnv(gym.Env[np.ndarray, int]):
    """The course as a gymnasium environment with one-hot observations."""

    def __init__(self, course: Course, seed: int, random_start_fraction: float = 0.5, *,
                 gamma: float | None = None) -> None:
        """``gamma``: shape the reward as rl.dqn does for this discount; None: the plain reward."""
        self.mdp = GridMDP.from_course(course)
        # rl.dqn's shaping, gamma * phi(s') - phi(s) with phi of the Manhattan distance, never BFS
        self.shaping = self.mdp.shaping(gamma) if gamma is not None else None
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
        if self.shaping is not None:
            reward += float(self.shaping[s, action])
        return self._obs(), reward, terminated, self.t >= self.max_len, {}


class StopOnStablePath(BaseCallback):
    """Every ``every`` steps roll out the greedy path; stop when its length holds (as rl.training),
    for ``patience`` checks and, with ``span_per_move``, that many env steps per move of it."""

    def __init__(self, mdp: GridMDP, every: int = 1000, patience: int = 5,
                 span_per_move: float = 0.0) -> None:
        super().__init__()
        self.mdp = mdp
        self.every = every
        self.rule = StopRule(patience, span_per_move=span_per_move)
        self.length: int | None = None
        self.eye = torch.eye(mdp.n_states)

    def _on_step(self) -> bool:
        if self.n_calls % self.every:
            return True
        with torch.no_grad():
            q = self.model.q_net(self.eye.to(self.model.device)).cpu().numpy()
        path = self.mdp.greedy_path(q.argmax(axis=1))
        self.length = len(path) - 1 if path is not None else None
        return not self.rule.update(self.length, clock=self.n_calls)


#: SB3's gradient step every TRAIN_FREQ env steps, its target sync every TARGET_SYNC env steps
TRAIN_FREQ, TARGET_SYNC = 4, 500
#: setting -> (shaping, gamma, env steps between stop-rule checks, patience, env steps held per move)
_OURS = DQNConfig()
SETTINGS = {
    "matched": (True, _OURS.gamma, _OURS.check_every * TRAIN_FREQ, _OURS.patience,
                _OURS.hold_syncs_per_move * _OURS.target_sync_every * TRAIN_FREQ),
    "plain": (False, 0.99, 1_000, 5, 0.0),
}
#: SB3's network: its default MLP, or ours (one linear layer on the one-hot cell)
NETS = {"mlp": [64, 64], "linear": []}


def train_sb3(course: Course, seed: int, setting: str = "matched", net: str = "mlp",
              max_steps: int = 300_000) -> tuple[int | None, int, float]:
    """Train SB3's DQN in ``setting``; return (greedy path length or None, env steps, seconds)."""
    shaping, gamma, every, patience, span = SETTINGS[setting]
    env = GridEnv(course, seed, gamma=gamma if shaping else None)
    model = DQN("MlpPolicy", env, learning_rate=1e-3, buffer_size=50_000, learning_starts=1000,
                batch_size=64, gamma=gamma, train_freq=TRAIN_FREQ, target_update_interval=TARGET_SYNC,
                exploration_fraction=0.3, exploration_final_eps=0.05,
                policy_kwargs={"net_arch": NETS[net]}, seed=seed, device="cpu", verbose=0)
    callback = StopOnStablePath(env.mdp, every=every, patience=patience, span_per_move=span)
    t0 = time.perf_counter()
    model.learn(total_timesteps=max_steps, callback=callback)
    return callback.length, model.num_timesteps, time.perf_counter() - t0
