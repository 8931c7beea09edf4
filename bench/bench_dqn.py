"""DQN: time to a stable optimal path against stable-baselines3's DQN, medians over seeds.

The headline ratio is against SB3 given exactly our reward (the same potential-based shaping),
discount (1) and stop rule; the plain-reward SB3 run of session 1 (gamma 0.99, unshaped) is
reported beside it, labelled. ``sb3_baseline.py`` says what else differs (the implementation).

Run: python bench/bench_dqn.py [--seeds 5] [--no-sb3] [--no-plain] [--sizes 12,20,40]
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

from gridcourier.rl.bfs import shortest_length
from gridcourier.rl.dqn import DQNConfig, train
from gridcourier.rl.generate import random_course

DENSITY = 0.2


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--sizes", default="12,20")
    parser.add_argument("--no-sb3", action="store_true")
    parser.add_argument("--no-plain", action="store_true", help="skip SB3 on the plain reward")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1 is fastest here)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    sb3 = None
    if not args.no_sb3:
        try:
            import sb3_baseline as sb3
        except ImportError:
            print("stable-baselines3 is not installed: ours only (pip install stable-baselines3)")
    settings = [] if sb3 is None else ["matched"] + ([] if args.no_plain else ["plain"])
    rows = []
    print(f"# DQN, density {DENSITY:.0%}, {machine()}, torch threads {args.threads}")
    print("| course | ours median s | optimal | env steps | SB3 same reward median s | optimal | ratio "
          "| SB3 plain reward median s | optimal | ratio |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for size in (int(s) for s in args.sizes.split(",")):
        ours_t, ours_steps, ours_opt = [], [], 0
        base: dict[str, list[float]] = {k: [] for k in settings}
        base_opt = dict.fromkeys(settings, 0)
        for seed in range(args.seeds):
            course = random_course(size, size, DENSITY, seed)
            best = shortest_length(course)
            result, _ = train(course, DQNConfig(seed=seed))
            ours_t.append(result.seconds)
            ours_steps.append(result.steps)
            ours_opt += result.optimal
            row: list[object] = [size, seed, result.seconds, result.steps, result.optimal]
            for setting in ("matched", "plain"):
                if setting in settings and sb3 is not None:
                    length, steps, seconds = sb3.train_sb3(course, seed, setting)
                    base[setting].append(seconds)
                    base_opt[setting] += length == best
                    row += [seconds, steps, length == best]
                else:
                    row += ["", "", ""]
            rows.append(row)
        ours = median(ours_t)
        cells = [f"{size}x{size}", f"{ours:.2f}", f"{ours_opt}/{args.seeds}", f"{median(ours_steps):.0f}"]
        for setting in ("matched", "plain"):
            if base.get(setting):
                theirs = median(base[setting])
                cells += [f"{theirs:.2f}", f"{base_opt[setting]}/{args.seeds}", f"{theirs / ours:.1f}x"]
            else:
                cells += ["-", "-", "-"]
        print("| " + " | ".join(cells) + " |", flush=True)
    write_csv("dqn.csv", ["size", "seed", "seconds", "steps", "optimal", "sb3_seconds", "sb3_steps",
                          "sb3_optimal", "sb3_plain_seconds", "sb3_plain_steps", "sb3_plain_optimal"], rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
