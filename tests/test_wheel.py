"""The wheel installs like a package: under its own name only, with what its commands read at run time.

Built here without build isolation (nothing is downloaded), installed into a fresh virtual
environment without the repository on its path, and run from a folder outside the repository.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("dist")
    build = tmp_path_factory.mktemp("build")
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                           "-q", "-w", str(out), str(ROOT)], capture_output=True, text=True,
                          cwd=build, check=False)
    assert done.returncode == 0, done.stderr
    (built,) = out.glob("gridcourier-*.whl")
    return built


def test_the_wheel_installs_only_under_the_project_name(wheel: Path) -> None:
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith((".dist-info", ".data"))}
    assert tops == {"gridcourier"}, tops
    for floor in ("rl", "runtime", "console", "hub", "launch"):
        assert f"gridcourier/{floor}/__init__.py" in names
    assert "gridcourier/examples/warehouse.txt" in names
    assert "gridcourier/examples/runtime.toml" in names
    meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
    text = zipfile.ZipFile(wheel).read(meta).decode()
    assert "License-Expression: MIT" in text and "Classifier: " in text and "Project-URL: " in text
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)


def test_the_installed_demo_runs_headless_outside_the_repository(wheel: Path, tmp_path: Path) -> None:
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    purelib = "import sysconfig; print(sysconfig.get_paths()['purelib'])"
    site = Path(subprocess.run([str(python), "-c", purelib], capture_output=True, text=True,
                               check=True).stdout.strip())
    # the dependencies come from this environment (a path line, so its .pth files, the editable
    # install's among them, are not run); gridcourier itself only from the wheel
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    done = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps",
                           "-q", str(wheel)], capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["HOME"] = str(tmp_path)
    where = subprocess.run([str(python), "-c", "import gridcourier.launch, gridcourier.rl; "
                            "print(gridcourier.launch.__file__, gridcourier.rl.__file__)"],
                           capture_output=True, text=True, cwd=elsewhere, env=env, check=True).stdout
    assert str(ROOT) not in where and str(site) in where, where
    done = subprocess.run([str(env_dir / "bin" / "gridcourier"), "demo", "--headless", "--timeout", "60",
                           "--speed", "1.8"],
                          capture_output=True, text=True, cwd=elsewhere, env=env, timeout=180, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert summary["arrived"] is True and summary["optimal"] is True
