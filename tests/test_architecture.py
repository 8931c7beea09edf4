"""The import rules of the house style, checked rather than hoped for."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

from blocking import run_without

ROOT = Path(__file__).resolve().parents[1]
STDLIB_ONLY = ["gridcourier/errors.py", "gridcourier/grid.py", "gridcourier/protocol.py",
               "gridcourier/fileio.py", "gridcourier/cli.py", "gridcourier/mqtt_url.py",
               "gridcourier/signing.py"]
LAPTOP_ONLY = {"rl", "console", "torch", "numpy", "textual"}


def imported_roots(path: Path) -> set[str]:
    """Top-level names of every module ``path`` imports (at any depth, lazily or not)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    roots: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            roots.add(node.module.split(".")[0])
    return roots


def test_runtime_imports_no_laptop_package() -> None:
    files = sorted((ROOT / "runtime").rglob("*.py"))
    assert files, "runtime/ has no modules"
    for path in files:
        bad = imported_roots(path) & LAPTOP_ONLY
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_only_the_blob_server_imports_starlette_and_uvicorn() -> None:
    for path in sorted(ROOT.glob("*/*.py")):
        if path.parts[-2] in ("tests", "bench", ".venv") or path.name == "blob_server.py":
            continue
        assert not imported_roots(path) & {"starlette", "uvicorn"}, path


def test_shared_modules_are_stdlib_only() -> None:
    allowed = set(sys.stdlib_module_names) | {"gridcourier"}
    for name in STDLIB_ONLY:
        extra = imported_roots(ROOT / name) - allowed
        assert not extra, f"{name} imports {sorted(extra)}"


def test_rl_never_imports_console_or_runtime() -> None:
    for path in sorted((ROOT / "rl").rglob("*.py")):
        bad = imported_roots(path) & {"console", "runtime", "textual"}
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_only_the_dqn_module_imports_torch() -> None:
    users = {p.name for p in (ROOT / "rl").rglob("*.py") if "torch" in imported_roots(p)}
    assert users <= {"dqn.py"}


def test_cli_help_needs_no_third_party_package() -> None:
    done = run_without({"numpy", "torch", "textual"}, (
        "from gridcourier.cli import main\n"
        "try:\n"
        "    main(['--help'])\n"
        "except SystemExit as e:\n"
        "    sys.exit(e.code)\n"))
    assert done.returncode == 0, done.stderr
    assert "train" in done.stdout


def test_missing_numpy_is_a_clear_error(tmp_path: Path) -> None:
    course = tmp_path / "c.txt"
    course.write_text("S.\n.D\n")
    done = run_without({"numpy"}, (
        "from gridcourier.cli import main\n"
        f"sys.exit(main(['train', {str(course)!r}, '--algo', 'q']))\n"))
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1, done.stderr
    assert "needs numpy, which is not installed" in done.stderr
