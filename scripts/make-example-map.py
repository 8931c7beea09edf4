"""Write the example floor plan (examples/office.*) and the README's picture of a delivery on it.

Run: .venv/bin/python scripts/make-example-map.py   (deterministic: the same files every time)
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from floorplans import building, write_ros_map  # noqa: E402

EXE = str(Path(sys.executable).parent / "gridcourier")
ORIGIN = (-2.0, -1.5, 0.0)


def main() -> int:
    examples = ROOT / "examples"
    img, rooms = building(30.0, 20.0, 0.05, seed=7)
    write_ros_map(examples, "office", img, 0.05, ORIGIN, image_format="png")
    lines = ["# Named places of examples/office.yaml, in metres in the map's frame (or cell = [row, col]).\n"]
    for name, (x, y) in rooms.items():
        lines.append(f'\n["{name}"]\nx = {x + ORIGIN[0]:.2f}\ny = {y + ORIGIN[1]:.2f}\n')
    (examples / "office-places.toml").write_text("".join(lines))
    run = [EXE, "course", "import", "examples/office.yaml", "--cell", "0.1", "--robot-radius", "0.18",
           "--margin", "0.05", "--places", "examples/office-places.toml", "--source", "south 1",
           "--out", "examples/office.json"]
    subprocess.run(run, cwd=ROOT, check=True)
    subprocess.run([EXE, "deliver", "examples/office.json", "--stops", "north 3,south 5,north 6",
                    "--out", "/tmp/office-job.json"], cwd=ROOT, check=True)
    subprocess.run([EXE, "course", "export", "examples/office.json", "docs/office-delivery.png", "--job",
                    "/tmp/office-job.json"], cwd=ROOT, check=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
