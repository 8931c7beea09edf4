"""Run Python code in a fresh interpreter where some packages cannot be imported (as on a bare Pi)."""

from __future__ import annotations

import subprocess
import sys


def run_without(packages: set[str], body: str) -> subprocess.CompletedProcess[str]:
    """Run ``body`` with ``packages`` made unimportable; returns the finished process."""
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        f"        if name.split('.')[0] in {sorted(packages)!r}:\n"
        "            raise ModuleNotFoundError(f'No module named {name!r}', name=name)\n"
        "sys.meta_path.insert(0, Block())\n"
        + body
    )
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
