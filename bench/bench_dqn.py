"""DQN: time to a stable optimal path against stable-baselines3's DQN, medians over seeds.

The headline ratio is against SB3 given exactly our reward (the same potential-based shaping),
discount and stop rule, with its default MLP and with our network (one linear layer on the
one-hot cell); the plain-reward SB3 run of session 1 (gamma 0.99, unshaped) is reported beside
them, labelled. ``sb3_baseline.py`` says what else differs (the implementation).

Run: python bench/bench_dqn.py [--seeds 5] [--no-sb3] [--no-plain] [--sizes 12,20,40,100] [--sb3-max 20]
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
#: SB3's runs: (reward setting, network), see sb3_baseline.py
RUNS = [("matched", "mlp"), ("matched", "linear"), ("plain", "mlp")]
LABELS = {("matched", "mlp"): "SB3 same reward, its MLP",
          ("matched", "linear"): "SB3 same reward, our linear network",
          ("plain", "mlp"): "SB3 plain reward, its MLP"}


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--sizes", default="12,20,40,100")
    parser.add_argument("--sb3-max", type=int, default=20,
                        help="largest side SB3 runs on (its 300,000-step budget ends larger runs)")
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
    runs = [] if sb3 is None else [r for r in RUNS if not (args.no_plain and r[0] == "plain")]
    rows = []
    print(f"# DQN, density {DENSITY:.0%}, {machine()}, torch threads {args.threads}")
    header = ["course", "ours median s", "optimal", "env steps"]
    for run in runs:
        header += [f"{LABELS[run]} median s", "optimal", "ratio"]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for size in (int(s) for s in args.sizes.split(",")):
        ours_t, ours_steps, ours_opt = [], [], 0
        base: dict[tuple[str, str], list[float]] = {r: [] for r in runs}
        base_opt = dict.fromkeys(runs, 0)
        for seed in range(args.seeds):
            course = random_course(size, size, DENSITY, seed)
            best = shortest_length(course)
            result, _ = train(course, DQNConfig(seed=seed))
            ours_t.append(result.seconds)
            ours_steps.append(result.steps)
            ours_opt += result.optimal
            rows.append([size, seed, "ours", "", result.seconds, result.steps, result.optimal])
            for run in runs if size <= args.sb3_max else []:
                assert sb3 is not None
                length, steps, seconds = sb3.train_sb3(course, seed, run[0], run[1])
                base[run].append(seconds)
                base_opt[run] += length == best
                rows.append([size, seed, "sb3", "/".join(run), seconds, steps, length == best])
        ours = median(ours_t)
        cells = [f"{size}x{size}", f"{ours:.2f} (worst {max(ours_t):.2f})", f"{ours_opt}/{args.seeds}",
                 f"{median(ours_steps):.0f}"]
        for run in runs:
            if not base[run]:
                cells += ["-", "-", "-"]
                continue
            theirs = median(base[run])
            cells += [f"{theirs:.2f}", f"{base_opt[run]}/{args.seeds}", f"{theirs / ours:.1f}x"]
        print("| " + " | ".join(cells) + " |", flush=True)
    write_csv("dqn.csv", ["size", "seed", "learner", "setting", "seconds", "steps", "optimal"], rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
