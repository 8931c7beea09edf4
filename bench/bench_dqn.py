"""DQN: time to a stable optimal path against stable-baselines3's DQN, medians over seeds.

Run: python bench/bench_dqn.py [--seeds 5] [--no-sb3] [--sizes 12,20,40]
stable-baselines3 is installed for this benchmark only (pip install stable-baselines3).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch
from common import machine, median, write_csv

from rl.bfs import shortest_length
from rl.dqn import DQNConfig, train
from rl.generate import random_course

DENSITY = 0.2


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--sizes", default="12,20")
    parser.add_argument("--no-sb3", action="store_true")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1 is fastest here)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    sb3 = None
    if not args.no_sb3:
        try:
            import sb3_baseline as sb3
        except ImportError:
            print("stable-baselines3 is not installed: ours only")
    rows = []
    print(f"# DQN, density {DENSITY:.0%}, {machine()}, torch threads {args.threads}")
    print("| course | ours median s | optimal | env steps | SB3 median s | SB3 optimal | ratio |")
    print("|---|---|---|---|---|---|---|")
    for size in (int(s) for s in args.sizes.split(",")):
        ours_t, ours_steps, ours_opt, base_t, base_opt = [], [], 0, [], 0
        for seed in range(args.seeds):
            course = random_course(size, size, DENSITY, seed)
            best = shortest_length(course)
            result, _ = train(course, DQNConfig(seed=seed))
            ours_t.append(result.seconds)
            ours_steps.append(result.steps)
            ours_opt += result.optimal
            row = [size, seed, result.seconds, result.steps, result.optimal, "", "", ""]
            if sb3 is not None:
                length, steps, seconds = sb3.train_sb3(course, seed)
                base_t.append(seconds)
                base_opt += length == best
                row[5:] = [seconds, steps, length == best]
            rows.append(row)
        ours = median(ours_t)
        base = median(base_t) if base_t else None
        print(f"| {size}x{size} | {ours:.2f} | {ours_opt}/{args.seeds} | {median(ours_steps):.0f} | "
              f"{'-' if base is None else f'{base:.2f}'} | {f'{base_opt}/{args.seeds}' if base_t else '-'} | "
              f"{f'{base / ours:.1f}x' if base else '-'} |", flush=True)
    write_csv("dqn.csv", ["size", "seed", "seconds", "steps", "optimal", "sb3_seconds", "sb3_steps",
                          "sb3_optimal"], rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
