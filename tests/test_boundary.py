"""The controller sees the simulated world only through driver interfaces.

`station/`, `plans/` and `reconstruction/` must not import simulator ground truth. The one door
is `station/station_file.py` building devices with `sim.station` (what `driver: sim` means), and
`station/cli.py` registering the simulator's own commands from `sim.cli`.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CONTROLLER_PACKAGES = ("station", "plans", "reconstruction")
ALLOWED_SIM_IMPORTS = {
    "station/station_file.py": {"sim.station"},
    "station/cli.py": {"sim.cli"},
}
TRUTH_ATTRIBUTES = {"world", "last_truth"}


def _imports(tree: ast.AST) -> set[str]:
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            found.update(f"{node.module}.{a.name}" for a in node.names if node.module == "sim")
        elif isinstance(node, ast.Call):
            fn = node.func
            name = fn.attr if isinstance(fn, ast.Attribute) else getattr(fn, "id", "")
            if (
                name in ("import_module", "__import__")
                and node.args
                and isinstance(node.args[0], ast.Constant)
                and isinstance(node.args[0].value, str)
            ):
                found.add(node.args[0].value)
    return found


def violations(rel: str, source: str) -> list[str]:
    tree = ast.parse(source, filename=rel)
    allowed = ALLOWED_SIM_IMPORTS.get(rel, set())
    bad = [
        f"{rel} imports {m}"
        for m in sorted(_imports(tree))
        if (m == "sim" or m.startswith("sim.")) and m not in allowed
    ]
    bad += [
        f"{rel}:{n.lineno} reads .{n.attr}"
        for n in ast.walk(tree)
        if isinstance(n, ast.Attribute) and n.attr in TRUTH_ATTRIBUTES
    ]
    return bad


def controller_files():
    for pkg in CONTROLLER_PACKAGES:
        yield from sorted((ROOT / pkg).rglob("*.py"))


def test_controller_never_imports_simulator_truth():
    bad = []
    for path in controller_files():
        bad += violations(path.relative_to(ROOT).as_posix(), path.read_text())
    assert not bad, "simulator ground truth reached from controller code:\n" + "\n".join(bad)


def test_there_is_controller_code_to_check():
    assert len(list(controller_files())) >= 3


@pytest.mark.parametrize(
    "source",
    [
        "import sim.world\n",
        "from sim.plants.model import Plant\n",
        "from sim import world\n",
        "import importlib\nimportlib.import_module('sim.world')\n",
        "def f(t):\n    return t.world.plant\n",
    ],
)
def test_the_checker_catches_violations(source):
    assert violations("plans/example.py", source)


def test_the_door_is_only_open_where_declared():
    assert not violations("station/station_file.py", "from sim.station import build_sim_station\n")
    assert violations("station/recipe.py", "from sim.station import build_sim_station\n")


# The packages below the controller never import it (ARCHITECTURE.md, "Who owns what"):
# a format both sides need lives in the lower package.  Benchmarks in sim/bench drive the
# station on purpose.
BELOW_STATION = ("drivers", "plans", "reconstruction", "sim")
MAY_IMPORT_STATION = ("sim/bench/",)


def station_imports(rel: str, source: str) -> list[str]:
    if rel.startswith(MAY_IMPORT_STATION):
        return []
    return [f"{rel} imports {m}" for m in sorted(_imports(ast.parse(source, filename=rel)))
            if m == "station" or m.startswith("station.")]


def test_lower_packages_never_import_the_station():
    bad = []
    for pkg in BELOW_STATION:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            bad += station_imports(rel, path.read_text())
    assert not bad, "controller code reached from below it:\n" + "\n".join(bad)


def test_the_layering_checker_catches_a_station_import():
    assert station_imports("reconstruction/x.py", "from station.scan import read_index\n")
    assert not station_imports("sim/bench/x.py", "from station.scan import read_index\n")
