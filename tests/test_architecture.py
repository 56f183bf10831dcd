"""The layout shows the data flow: small modules, dependencies that point one way, no import cycle."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PKG = ROOT / "glider_torchrl"
# each layer may import only the layers before it: first the leaves (`checks`, the key table `keys`, the table of
# removed options `removed`), last what the command-line scripts share (`cli`)
LAYERS = [
    "checks",
    "keys",
    "removed",
    "sim",
    "env",
    "mission",
    "guidance",
    "onboard",
    "rl",
    "deploy",
    "eval",
    "config",
    "sweep",
    "cli",
]


def _modules():
    for path in sorted(PKG.rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        yield name, path, path.name == "__init__.py"


def _imports(name: str, path: Path, is_pkg: bool) -> set[str]:
    """Every glider_torchrl module this file imports, at the top or inside a function."""
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("glider_torchrl")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                mod = ".".join(base[: len(base) - node.level + 1] + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.startswith("glider_torchrl"):
                out.add(mod)
                out |= {f"{mod}.{a.name}" for a in node.names}
    known = {n for n, _, _ in _modules()}
    return {m for m in out if m in known and m != name}


def _graph():
    return {name: _imports(name, path, pkg) for name, path, pkg in _modules()}


def test_the_graph_is_read():
    g = _graph()
    assert "glider_torchrl.env.observation" in g["glider_torchrl.env.cluster"]
    assert "glider_torchrl.guidance.planner" in g["glider_torchrl.onboard.switch"]


def test_no_import_cycle():
    g = _graph()
    state: dict[str, int] = {}

    def visit(n, stack):
        state[n] = 1
        for m in g[n]:
            if m.startswith(n + "."):  # a package importing its own submodules is not a cycle
                continue
            if state.get(m) == 1:
                pytest.fail("import cycle: " + " -> ".join(stack + [n, m]))
            if not state.get(m):
                visit(m, stack + [n])
        state[n] = 2

    for n in g:
        if not state.get(n):
            visit(n, [])


def _layer(mod: str) -> int:
    return LAYERS.index(mod.split(".")[1])


def test_dependencies_point_one_way():
    bad = [(n, m) for n, deps in _graph().items() for m in deps if n != "glider_torchrl" and _layer(m) > _layer(n)]
    assert bad == []


def test_the_leaves_import_nothing_of_the_package():
    """The key table and the table of removed options are read by every layer, so they import none."""
    g = _graph()
    assert g["glider_torchrl.keys"] == set() and g["glider_torchrl.removed"] == set()


def test_the_simulation_has_no_torchrl():
    for name, path, _ in _modules():
        if ".sim" in name:
            tree = ast.parse(path.read_text())
            mods = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
            mods += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
            assert not any(m.startswith(("torchrl", "tensordict")) for m in mods), f"{name} imports TorchRL"


@pytest.mark.parametrize("name,path,pkg", list(_modules()))
def test_function_sizes(name, path, pkg):
    """Line lengths and layout are ruff's (pyproject.toml); what it does not cap: a function reads on two screens
    (110 lines, formatted)."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            size = node.end_lineno - node.lineno + 1
            assert size <= 110, f"{name}.{node.name}: {size} lines"
