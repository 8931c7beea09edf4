"""The paper's experiment: Q-learning versus DQN training time as obstacle density rises.

Fixed grid size, densities 0-40%, medians over seeds; writes bench/out/paper.csv and
bench/out/paper.png (training time against density, one line per learner, like the paper's figure).

Run: python bench/bench_paper.py [--size 10] [--seeds 5]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import OUT, machine, median, write_csv

from gridcourier.rl import dqn, qlearning
from gridcourier.rl.generate import random_course

DENSITIES = [0.0, 0.1, 0.2, 0.3, 0.4]


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--size", type=int, default=10)
    parser.add_argument("--seeds", type=int, default=5)
    args = parser.parse_args()
    rows = []
    summary: dict[str, list[float]] = {"q": [], "dqn": []}
    print(f"# Paper experiment, {args.size}x{args.size}, {machine()}")
    print("| density | Q median s | Q optimal | DQN median s | DQN optimal | DQN env steps |")
    print("|---|---|---|---|---|---|")
    for density in DENSITIES:
        times: dict[str, list[float]] = {"q": [], "dqn": []}
        optimal = {"q": 0, "dqn": 0}
        dqn_steps = []
        for seed in range(args.seeds):
            course = random_course(args.size, args.size, density, seed)
            for algo in ("q", "dqn"):
                if algo == "q":
                    result, _ = qlearning.train(course, qlearning.QConfig(seed=seed))
                else:
                    result, _ = dqn.train(course, dqn.DQNConfig(seed=seed))
                    dqn_steps.append(result.steps)
                times[algo].append(result.seconds)
                optimal[algo] += result.optimal
                rows.append([args.size, density, seed, algo, result.seconds, result.steps,
                             result.episodes, result.optimal])
        for algo in times:
            summary[algo].append(median(times[algo]))
        print(f"| {density:.0%} | {summary['q'][-1]:.4f} | {optimal['q']}/{args.seeds} | "
              f"{summary['dqn'][-1]:.2f} | {optimal['dqn']}/{args.seeds} | {median(dqn_steps):.0f} |",
              flush=True)
    write_csv("paper.csv", ["size", "density", "seed", "algo", "seconds", "steps", "episodes",
                            "optimal"], rows)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed: no plot")
        return 0
    fig, ax = plt.subplots(figsize=(6, 4))
    pct = [d * 100 for d in DENSITIES]
    ax.plot(pct, summary["q"], marker="o", label="Q-learning")
    ax.plot(pct, summary["dqn"], marker="s", label="DQN")
    ax.set_xlabel("obstacle density (%)")
    ax.set_ylabel("median training time (s)")
    ax.set_yscale("log")
    ax.set_title(f"Training time to a stable path, {args.size}x{args.size}, {args.seeds} seeds")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    OUT.mkdir(exist_ok=True)
    fig.savefig(OUT / "paper.png", dpi=120)
    print(f"plot: {OUT / 'paper.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
