"""The paper's experiment: Q-learning versus DQN training time as obstacle density rises, then
on the courses where the two differ: spirals, mazes and rooms with one door.

Fixed grid size, densities 0-40%, medians over seeds; writes bench/out/paper.csv and
bench/out/paper.png (training time against density, one line per learner, like the paper's figure).
The deceptive courses (``rl/generate.py``: spirals, mazes, one-door rooms, U-shaped dead ends)
come at 11x11, 21x21 and 40x40, each learner with its defaults except the DQN's step budget
(``--dqn-steps``), with BFS's length as the judge; a run that ends without a path counts as not
optimal, at the time it took. The spiral has one layout per size: its seeds are the learners'.

Run: python bench/bench_paper.py [--size 10] [--seeds 5] [--dqn-steps 3000000] [--deceptive-sizes 11,21,40]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import OUT, machine, median, write_csv

from gridcourier.rl import dqn, qlearning
from gridcourier.rl.generate import maze_course, random_course, room_course, spiral_course, u_trap_course

DENSITIES = [0.0, 0.1, 0.2, 0.3, 0.4]


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--size", type=int, default=10)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--dqn-steps", type=int, default=3_000_000,
                        help="the DQN's budget of env steps on the deceptive courses")
    parser.add_argument("--deceptive-sizes", default="11,21,40")
    parser.add_argument("--deceptive-only", action="store_true", help="skip the density sweep")
    args = parser.parse_args()
    sizes = [int(n) for n in args.deceptive_sizes.split(",")]
    if args.deceptive_only:
        deceptive(args.seeds, args.dqn_steps, sizes)
        return 0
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
    deceptive(args.seeds, args.dqn_steps, sizes)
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


def deceptive(seeds: int, dqn_steps: int, sizes: list[int]) -> None:
    """Q-learning and DQN on spirals, mazes, one-door rooms and U-shaped dead ends."""
    print(f"\n# Deceptive courses, {seeds} seeds, DQN budget {dqn_steps:,} env steps, {machine()}")
    print("| course | BFS moves | Q median s | Q optimal | DQN median s | DQN worst s | DQN optimal "
          "| DQN found no path |")
    print("|---|---|---|---|---|---|---|---|")
    rows = []
    for size in sizes:
        for kind, make in (("spiral", lambda seed, n=size: spiral_course(n)),
                           ("maze", lambda seed, n=size: maze_course(n, seed)),
                           ("one-door room", lambda seed, n=size: room_course(max(n, 8), seed)),
                           ("U-shaped dead end", lambda seed, n=size: u_trap_course(max(n, 8), seed))):
            times: dict[str, list[float]] = {"q": [], "dqn": []}
            optimal = {"q": 0, "dqn": 0}
            lost = 0
            best = []
            for seed in range(seeds):
                course = make(seed)
                q, _ = qlearning.train(course, qlearning.QConfig(seed=seed))
                d, _ = dqn.train(course, dqn.DQNConfig(seed=seed, max_steps=dqn_steps))
                best.append(q.bfs_length or 0)
                for algo, result in (("q", q), ("dqn", d)):
                    times[algo].append(result.seconds)
                    optimal[algo] += result.optimal
                    rows.append([kind, size, seed, algo, result.seconds, result.steps, result.optimal])
                lost += d.path is None
            print(f"| {kind} {size}x{size} | {median(best):.0f} | {median(times['q']):.3f} | "
                  f"{optimal['q']}/{seeds} | {median(times['dqn']):.1f} | {max(times['dqn']):.1f} | "
                  f"{optimal['dqn']}/{seeds} | {lost}/{seeds} |", flush=True)
    write_csv("paper_deceptive.csv", ["course", "size", "seed", "algo", "seconds", "steps", "optimal"], rows)


if __name__ == "__main__":
    sys.exit(main())
