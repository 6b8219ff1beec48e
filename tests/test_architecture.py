"""The package import graph: one-way layers and no cycles (parsed with ``ast``, nothing imported).

Layers, bottom to top (an import may only go down or stay within its layer's rules):

* ``detectors``: generic signal processing on records; imports neither ``amb_env`` nor ``agents``;
* ``amb_env``: the rig; ``amb_env.model`` → ``amb_env.sim`` → ``amb_env.records`` →
  ``amb_env.discrepancy`` → ``amb_env.envs``. Only ``amb_env.envs`` may import ``detectors``;
  nothing in ``amb_env`` imports ``agents``;
* ``agents``: on top of both.

Every import counts, including the ones inside functions (lazy imports hide cycles, they do not
remove them).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("amb_env", "detectors", "agents")
#: Rank of each layer of amb_env; a module may import modules of its own rank or lower.
#: ``amb_env.testing`` (test oracles) sits above everything: no package module may import it.
AMB_LAYERS = {"": 0, "model": 1, "sim": 2, "records": 2, "discrepancy": 3, "envs": 4, "testing": 5}


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """Module → the package modules it imports (absolute and relative, at any depth)."""
    modules = {_module_name(p, root): p for pkg in PACKAGES for p in (root / pkg).rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        is_pkg = path.name == "__init__.py"
        edges: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    pkg = name.split(".") if is_pkg else name.split(".")[:-1]
                    pkg = pkg[: len(pkg) - (node.level - 1)]
                    base = ".".join(pkg + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            for t in targets:
                while t and t not in modules:  # `import amb_env.model.rigs` names a module; trim attributes
                    t = t.rpartition(".")[0]
                if t and t != name:
                    edges.add(t)
        graph[name] = edges
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as a list of modules (first = last), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state and (c := visit(m)):
                return c
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (c := visit(n)):
            return c
    return None


def _layer(module: str) -> tuple[str, int | None]:
    parts = module.split(".")
    if parts[0] != "amb_env":
        return parts[0], None
    sub = parts[1] if len(parts) > 1 and parts[1] in AMB_LAYERS else ""
    return "amb_env", AMB_LAYERS.get(sub, 0)


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    """Edges that go the wrong way between the layers of the module docstring."""
    bad = []
    for a, targets in graph.items():
        pa, ra = _layer(a)
        for b in targets:
            pb, rb = _layer(b)
            if pa == "detectors" and pb != "detectors":
                bad.append(f"{a} -> {b}: detectors must not import {pb}")
            elif pa == "amb_env" and pb == "agents":
                bad.append(f"{a} -> {b}: amb_env must not import agents")
            elif pa == "amb_env" and pb == "detectors" and not a.startswith("amb_env.envs"):
                bad.append(f"{a} -> {b}: only amb_env.envs may import detectors")
            elif b == "amb_env.testing":
                bad.append(f"{a} -> {b}: amb_env.testing holds test oracles; the package must not use it")
            elif pa == pb == "amb_env" and ra is not None and rb is not None and rb > ra:
                bad.append(f"{a} -> {b}: amb_env layer {ra} imports the higher layer {rb}")
    return sorted(bad)


def test_package_import_graph_has_no_cycle():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_imports_go_one_way():
    assert layer_violations(import_graph()) == []


def test_amb_env_top_level_is_small():
    top = sorted(p.name for p in (ROOT / "amb_env").glob("*.py"))
    assert len(top) <= 6, top


@pytest.mark.parametrize("source, expect", [
    ({"detectors/x.py": "def f():\n    from amb_env.model import build\n"}, "detectors must not import"),
    ({"amb_env/model/x.py": "import amb_env.envs.core\n"}, "imports the higher layer"),
    ({"amb_env/sim/x.py": "from detectors import goertzel\n"}, "only amb_env.envs may import detectors"),
    ({"amb_env/sim/x.py": "from agents import base\n"}, "must not import agents"),
])
def test_checker_catches_wrong_way_imports(tmp_path, source, expect):
    """The checker itself can fail: a planted wrong-way import is reported."""
    tree = {"amb_env/__init__.py": "", "amb_env/model/__init__.py": "", "amb_env/model/build.py": "",
            "amb_env/sim/__init__.py": "", "amb_env/envs/__init__.py": "", "amb_env/envs/core.py": "",
            "detectors/__init__.py": "", "detectors/goertzel.py": "", "agents/__init__.py": "",
            "agents/base.py": "", **source}
    for rel, text in tree.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    bad = layer_violations(import_graph(tmp_path))
    assert any(expect in b for b in bad), bad


def test_checker_catches_cycles(tmp_path):
    for rel, text in {"amb_env/__init__.py": "", "amb_env/envs/__init__.py": "",
                      "amb_env/envs/a.py": "def f():\n    from amb_env.envs.b import g\n",
                      "amb_env/envs/b.py": "from amb_env.envs import a\n",
                      "detectors/__init__.py": "", "agents/__init__.py": ""}.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    cycle = find_cycle(import_graph(tmp_path))
    assert cycle is not None and set(cycle) == {"amb_env.envs.a", "amb_env.envs.b"}


def test_detector_defaults_equal_the_rig_constants():
    """``detectors`` keeps its own defaults (it never imports amb_env); they are the rigs' values."""
    import amb_env.constants as rig_constants
    import detectors.defaults as detector_defaults

    assert detector_defaults.FS_HZ == rig_constants.FS_HZ
    assert detector_defaults.BLOCK == rig_constants.BLOCK
