"""The package's layers import only downward, and no module imports itself in a circle.

The allowed order (also in docs/design.md), lowest first; a module may import from its own
layer and from the layers before it:

    errors < model < sim < io < studies < jobs < parallel < (cli, __init__, __main__)

``parallel/cores.py`` is special only in that ``wetjax/__init__.py`` imports it first; it imports
nothing but ``errors``, which the same rule already allows.
"""

from __future__ import annotations

import ast
import os

import pytest

PACKAGE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "wetjax")
LAYERS = ["errors", "model", "sim", "io", "studies", "jobs", "parallel", "top"]


def _modules() -> dict[str, str]:
    """Dotted module name -> file, for every Python file of the package."""
    out = {}
    for folder, _, files in os.walk(PACKAGE):
        for name in files:
            if name.endswith(".py"):
                path = os.path.join(folder, name)
                rel = os.path.relpath(path, os.path.dirname(PACKAGE))[:-3].split(os.sep)
                if rel[-1] == "__init__":
                    rel = rel[:-1]
                out[".".join(rel)] = path
    return out


def _layer(module: str) -> str:
    parts = module.split(".")
    if len(parts) == 1:
        return "top"
    if parts[1] in LAYERS:
        return parts[1]
    return "top"  # cli, __main__


def _imports(module: str, path: str, modules: dict[str, str]) -> set[str]:
    """The wetjax modules ``module`` imports (relative imports resolved; ``from X import name``
    counts as X.name when that is a module, else X)."""
    tree = ast.parse(open(path).read(), path)
    package = module if path.endswith("__init__.py") else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("wetjax"))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if not target.startswith("wetjax"):
                continue
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                found.add(sub if sub in modules else target)
    return {m for m in found if m in modules and m != module}


@pytest.fixture(scope="module")
def graph():
    modules = _modules()
    return {m: _imports(m, p, modules) for m, p in modules.items()}


def test_every_import_goes_down_or_sideways(graph):
    upward = []
    for module, targets in graph.items():
        for target in targets:
            if target == "wetjax" and module.count(".") == 1 and _layer(module) == "top":
                continue
            if LAYERS.index(_layer(target)) > LAYERS.index(_layer(module)):
                upward.append(f"{module} -> {target}")
    assert not upward, "upward imports: " + ", ".join(sorted(upward))


def test_no_import_circle(graph):
    # package __init__ files re-export their layer; a module importing its own package's
    # __init__ would be a circle, which the graph search below finds like any other
    state: dict[str, int] = {}
    cycle: list[str] = []

    def visit(m, path):
        state[m] = 1
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                cycle.extend(path[path.index(t):] + [t] if t in path else [m, t])
                return True
            if state.get(t) is None and visit(t, path + [t]):
                return True
        state[m] = 2
        return False

    for m in sorted(graph):
        if m != "wetjax" and state.get(m) is None and visit(m, [m]):
            break
    assert not cycle, " -> ".join(cycle)


def test_the_rule_catches_a_violation(graph, tmp_path):
    """The checker itself: an upward import (model importing the runner) is reported."""
    fake = tmp_path / "fake.py"
    fake.write_text("from ..sim.runner import run\n")
    modules = _modules() | {"wetjax.model.fake": str(fake)}
    targets = _imports("wetjax.model.fake", str(fake), modules)
    assert targets == {"wetjax.sim.runner"}
    assert LAYERS.index(_layer("wetjax.sim.runner")) > LAYERS.index(_layer("wetjax.model.fake"))


def test_at_most_twelve_files_directly_in_the_package():
    direct = [f for f in os.listdir(PACKAGE) if f.endswith(".py")]
    assert len(direct) <= 12, direct


def test_jax_md_loads_only_the_submodules_wetjax_uses():
    """wetjax/_jax_md.py: a run imports jax-md's partition, not its energy (nn, e3nn, scipy)
    or rigid_body (jitted code at import), and jax-md's other modules still load when named."""
    import subprocess
    import sys

    script = (
        "import sys\n"
        "import wetjax as wj\n"
        "wj.enable_float64()\n"
        "particles, box = wj.configurations.random_box(20, 0.4, seed=1)\n"
        "scene, params = wj.Scene(box, bridges='minimal'), wj.Params(dt=5e-4)\n"
        "wj.run(scene, wj.initial_state(scene, particles, params), params, 20)\n"
        "assert 'jax_md.partition' in sys.modules\n"
        "assert not {'jax_md.energy', 'jax_md.rigid_body', 'jax_md.nn'} & set(sys.modules)\n"
        "import jax_md\n"
        "assert callable(jax_md.energy.soft_sphere_pair)\n"
        "assert not hasattr(jax_md, 'no_such_module')\n"
        "print('ok')\n")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-2000:]
