r"""The house's floors, checked rather than hoped for.

::

    top floor      launch/ (composition roots)   hub/ (blob server, embedded broker)
                       |  imports everything         |  ground only
    middle         console/ --> fleet/ --> rl/   runtime/  (console/ may import rl/ too)
                   coordinator/ --> fleet/        (the fleet's service; nobody below imports it)
                       |          |                  |
    ground floor   gridcourier/ (the contract: course, wire messages, signing, files, errors,
                                 the move table, the MQTT client and reconnect loop)

Each repository folder installs as ``gridcourier.<folder>`` (the ground floor is ``gridcourier``
itself). A string that names a module (``"gridcourier.rl.cli:cmd_train"``) counts as an import.
"""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import pytest
from blocking import run_without

ROOT = Path(__file__).resolve().parents[1]
GROUND = "gridcourier"
FLOORS = ("rl", "fleet", "coordinator", "runtime", "console", "hub", "launch")

#: floor -> the project floors it may import (the ground floor always).
MAY_IMPORT: dict[str, set[str]] = {
    GROUND: set(),
    "rl": set(),
    "fleet": {"rl"},
    "coordinator": {"fleet", "rl"},
    "runtime": set(),
    "console": {"rl", "fleet"},
    "hub": set(),
    "launch": {"rl", "fleet", "coordinator", "runtime", "console", "hub"},
}

#: floor -> third-party packages it may import anywhere in it.
THIRD_PARTY: dict[str, set[str]] = {
    GROUND: {"aiomqtt"},
    "rl": {"numpy", "torch", "PIL"},
    "fleet": {"numba", "numpy"},
    "coordinator": set(),
    "runtime": {"aiomqtt", "httpx", "pigpio", "lgpio", "rgpio"},
    "console": {"textual", "rich", "aiomqtt", "httpx", "textual_serve", "aiohttp"},
    "hub": {"starlette", "uvicorn", "amqtt"},
    "launch": set(),
}

#: I/O libraries with one owning module per floor, so swapping one touches one file.
OWNED = {"aiomqtt", "httpx", "pigpio", "lgpio", "rgpio", "starlette", "uvicorn", "amqtt", "torch",
         "textual_serve", "aiohttp", "PIL", "numba"}

_MODULE_STRING = re.compile(r"^gridcourier(\.\w+)+(:\w+)?$")


def floor_files(floor: str) -> list[Path]:
    """Every module of ``floor``'s folder."""
    files = sorted((ROOT / floor).rglob("*.py"))
    assert files, f"{floor}/ has no modules"
    return files


def floor_of(module: str) -> str | None:
    """The floor a dotted module name belongs to; None outside the project."""
    parts = module.split(".")
    if parts[0] != GROUND:
        return None
    return parts[1] if len(parts) > 1 and parts[1] in FLOORS else GROUND


def imports_of(path: Path) -> set[str]:
    """Every module ``path`` imports, lazily or not, and every module a string in it names."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path.relative_to(ROOT)}: relative import"
            names.add(node.module or "")
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) \
                and _MODULE_STRING.match(node.value):
            names.add(node.value.split(":")[0])
    return names


@pytest.mark.parametrize("floor", [GROUND, *FLOORS])
def test_each_floor_imports_only_the_floors_below_it(floor: str) -> None:
    allowed = MAY_IMPORT[floor] | {GROUND, floor}
    for path in floor_files(floor):
        for name in imports_of(path):
            target = floor_of(name)
            assert target is None or target in allowed, f"{path.relative_to(ROOT)} imports {name}"


@pytest.mark.parametrize("floor", [GROUND, *FLOORS])
def test_each_floor_uses_only_its_own_third_party_packages(floor: str) -> None:
    stdlib = set(sys.stdlib_module_names)
    allowed = THIRD_PARTY[floor] | (set().union(*THIRD_PARTY.values()) if floor == "launch" else set())
    for path in floor_files(floor):
        roots = {name.split(".")[0] for name in imports_of(path)} - stdlib - {GROUND}
        assert roots <= allowed, f"{path.relative_to(ROOT)} imports {sorted(roots - allowed)}"


@pytest.mark.parametrize("floor", [GROUND, *FLOORS])
def test_each_io_library_has_one_owning_module_per_floor(floor: str) -> None:
    owners: dict[str, list[str]] = {}
    for path in floor_files(floor):
        for lib in {name.split(".")[0] for name in imports_of(path)} & OWNED:
            owners.setdefault(lib, []).append(path.name)
    shared = {lib: names for lib, names in owners.items() if len(names) > 1}
    assert not shared, f"{floor}/: {shared}"


def test_nothing_imports_the_top_floor() -> None:
    for floor in (GROUND, "rl", "fleet", "coordinator", "runtime", "console", "hub"):
        for path in floor_files(floor):
            bad = {n for n in imports_of(path) if floor_of(n) == "launch"}
            assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"
    for floor in (GROUND, "rl", "fleet", "coordinator", "runtime", "console"):
        for path in floor_files(floor):
            bad = {n for n in imports_of(path) if floor_of(n) == "hub"}
            assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_the_ground_floor_imports_nothing_by_name() -> None:
    # a module named in a string is caught above; importlib or __import__ would hide the name
    for path in floor_files(GROUND):
        tree = ast.parse(path.read_text())
        names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)} | imports_of(path)
        assert not names & {"importlib", "__import__"}, f"{path.relative_to(ROOT)} imports by name"


def test_only_the_dqn_module_imports_torch() -> None:
    users = {p.name for p in floor_files("rl") if "torch" in {n.split(".")[0] for n in imports_of(p)}}
    assert users <= {"dqn.py"}
    init = (ROOT / "rl" / "__init__.py").read_text()
    assert "import" not in init.split('"""')[-1]


def test_the_executor_and_the_service_know_no_simulator_and_no_transport() -> None:
    drive = imports_of(ROOT / "runtime" / "motion" / "drive.py")
    assert not any(n.startswith("gridcourier.runtime.hardware.sim") for n in drive), sorted(drive)
    service = imports_of(ROOT / "runtime" / "service.py")
    links = {"gridcourier.runtime.link.mqtt_link", "gridcourier.runtime.link.blob_poller", "gridcourier.mqtt",
             "gridcourier.runtime.hardware.sim", "aiomqtt", "httpx"}
    assert not {n for n in service if any(n == m or n.startswith(m + ".") for m in links)}
    assert "def connect_mqtt" not in (ROOT / "runtime" / "service.py").read_text()


def test_every_folder_is_a_package_the_wheel_installs() -> None:
    import tomllib

    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    for floor in FLOORS:
        assert (ROOT / floor / "__init__.py").exists()
        assert config["package-dir"][f"gridcourier.{floor}"] == floor
        assert f"gridcourier.{floor}" in config["packages"]
        for room in sorted(d for d in (ROOT / floor).iterdir() if d.is_dir() and any(d.glob("*.py"))):
            assert (room / "__init__.py").exists(), room
            assert f"gridcourier.{floor}.{room.name}" in config["packages"], room
    for room in sorted(d for d in (ROOT / GROUND).iterdir() if d.is_dir() and any(d.glob("*.py"))):
        assert f"{GROUND}.{room.name}" in config["packages"], room
    # no top-level name that a distribution on the package index already has
    assert all(p == GROUND or p.startswith(GROUND + ".") for p in config["packages"])


def test_cli_help_needs_no_third_party_package() -> None:
    done = run_without({"numpy", "torch", "textual", "aiomqtt", "httpx"}, (
        "from gridcourier.launch.main import main\n"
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
        "from gridcourier.launch.main import main\n"
        f"sys.exit(main(['train', {str(course)!r}, '--algo', 'q']))\n"))
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1, done.stderr
    assert "needs numpy, which is not installed" in done.stderr


def test_the_ground_floor_has_no_import_cycle() -> None:
    """No two modules of the contract import each other, however indirectly (a ``TYPE_CHECKING``
    import counts: it is still a circle for a reader and for the type checker)."""
    def name_of(path: Path) -> str:
        parts = path.relative_to(ROOT / GROUND).with_suffix("").parts
        return ".".join((GROUND, *parts[:-1], *([] if parts[-1] == "__init__" else parts[-1:])))

    modules = {name_of(p): p for p in floor_files(GROUND)}
    # a package's modules may import what its __init__ gathers, never the package itself
    graph = {name: {m for m in imports_of(path) if m in modules and m != name}
             for name, path in modules.items()}

    def reaches(start: str, goal: str, seen: set[str]) -> bool:
        for nxt in graph[start]:
            if nxt == goal or (nxt not in seen and (seen.add(nxt) or reaches(nxt, goal, seen))):
                return True
        return False

    circles = sorted(name for name in graph if reaches(name, name, set()))
    assert not circles, f"modules on an import circle: {circles}"
