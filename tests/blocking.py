"""Run Python code in a fresh interpreter where some packages cannot be imported (as on a bare Pi)."""

from __future__ import annotations

import subprocess
import sys


def run_without(packages: set[str], body: str) -> subprocess.CompletedProcess[str]:
    """Run ``body`` with ``packages`` (and their submodules) unimportable; returns the finished process.

    ``packages`` are full dotted names: ``numpy``, or ``gridcourier.rl`` for one floor of this project.
    """
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        f"        if any(name == p or name.startswith(p + '.') for p in {sorted(packages)!r}):\n"
        "            raise ModuleNotFoundError(f'No module named {name!r}', name=name)\n"
        "sys.meta_path.insert(0, Block())\n"
        + body
    )
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
