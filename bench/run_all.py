"""Run every benchmark in turn (about 10 minutes on 2 cores with stable-baselines3 installed)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
SCRIPTS = ["bench_qlearning.py", "bench_paper.py", "bench_dqn.py", "bench_drive.py"]


def main() -> int:
    status = 0
    for script in SCRIPTS:
        print(f"\n## {script}", flush=True)
        status |= subprocess.run([sys.executable, str(HERE / script)], check=False).returncode
    return status


if __name__ == "__main__":
    sys.exit(main())
