"""The package layering, read from the source: sim <- collection <- policy <- app.

Every import counts, also those inside functions or under ``TYPE_CHECKING``: a lazy import is still
a dependency, it only moves the failure to run time.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sim", "collection", "policy", "app")  # each may import only the ones before it
FORBIDDEN = {
    "sim": ("collection", "policy", "app"),
    "collection": ("policy", "app"),
    "policy": ("app",),
    "policy.serving": ("policy.train",),
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@cache
def _modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _imported_names(name: str, path: Path) -> set[str]:
    """Every module name ``path`` imports (absolute, relative, ``importlib.import_module("...")``), anywhere."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            found.add(module)
            found.update(f"{module}.{alias.name}" for alias in node.names)  # ``from pkg import submodule``
        elif (
            isinstance(node, ast.Call)
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
            and getattr(node.func, "attr", getattr(node.func, "id", None)) in ("import_module", "__import__")
        ):
            found.add(node.args[0].value)
    return found


@cache
def _graph() -> dict[str, frozenset[str]]:
    """Module -> the project modules it imports (a name resolves to its longest project-module prefix)."""
    modules = _modules()
    graph = {}
    for name, path in modules.items():
        deps = set()
        for imported in _imported_names(name, path):
            while imported and imported not in modules:
                imported = imported.rpartition(".")[0]
            if imported and imported != name:
                deps.add(imported)
        graph[name] = frozenset(deps)
    return graph


def _within(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def test_every_package_is_scanned():
    modules = _modules()
    for pkg in PACKAGES:
        assert pkg in modules and any(m.startswith(pkg + ".") for m in modules)
    assert "policy.serving.client" in modules and "policy.train.trainer" in modules


def test_import_layering():
    violations = [
        f"{module} imports {dep}"
        for module, deps in sorted(_graph().items())
        for layer, banned in FORBIDDEN.items()
        if _within(module, layer)
        for dep in sorted(deps)
        if any(_within(dep, b) for b in banned)
    ]
    assert not violations, "layering (sim <- collection <- policy <- app; serving never uses train):\n" + "\n".join(
        violations
    )


def test_the_scan_sees_imports_inside_functions(tmp_path):
    path = tmp_path / "m.py"
    path.write_text(
        "def f():\n    from policy.train import trainer\n    import app.cli\n"
        "    return importlib.import_module('collection.names')\n"
    )
    names = _imported_names("sim.m", path)
    assert {"policy.train.trainer", "app.cli", "collection.names"} <= names


def _cycle(graph: dict[str, frozenset[str]], nodes: set[str]) -> list[str] | None:
    """One import cycle among ``nodes``, or None. Importing a module runs its ancestors' ``__init__``
    first, so an edge from a module to its own ancestor package is not a cycle; every other one is."""
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for dep in sorted(graph[node]):
            if dep not in nodes or _within(node, dep):
                continue
            if state.get(dep) == 1:
                return stack[stack.index(dep) :] + [dep]
            if dep not in state and (found := visit(dep)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(nodes):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_policy_has_no_import_cycles_even_through_function_level_imports():
    graph = _graph()
    cycle = _cycle(graph, {m for m in graph if _within(m, "policy")})
    assert cycle is None, "import cycle (move the shared piece to a module both import): " + " -> ".join(cycle)


def test_the_cycle_check_finds_a_cycle_hidden_in_a_function():
    graph = {"p": frozenset(), "p.a": frozenset({"p.b"}), "p.b": frozenset({"p.a", "p"})}
    assert _cycle(graph, set(graph)) == ["p.a", "p.b", "p.a"]
    assert _cycle({"p": frozenset({"p.a"}), "p.a": frozenset({"p"})}, {"p", "p.a"}) is None


# -- at run time --------------------------------------------------------------------------------------

_BLOCK_TORCH = """
import importlib.abc, sys
class NotInstalled(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('torch', 'transformers', 'safetensors', 'lerobot'):
            raise ModuleNotFoundError(f'No module named {name!r} (blocked: as if not installed)')
sys.meta_path.insert(0, NotInstalled())
"""


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=600)


def test_serving_client_imports_without_torch_loaded():
    result = _python("import policy.serving.client, sys; assert 'torch' not in sys.modules")
    assert result.returncode == 0, result.stderr


@pytest.mark.parametrize("module", ["policy.serving.client", "policy.serving"])
def test_serving_imports_without_torch_installed(module):
    code = _BLOCK_TORCH + (
        f"import {module}, sys\n"
        "from policy.serving import PolicyClient, packb, unpackb\n"
        "import numpy as np\n"
        "assert (unpackb(packb({'a': np.arange(3)}))['a'] == np.arange(3)).all()\n"
        "loaded = sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'transformers') "
        "or m.startswith(('policy.train', 'policy.model', 'policy.inference')))\n"
        "assert not loaded, loaded\n"
    )
    result = _python(code)
    assert result.returncode == 0, result.stderr


def test_lazy_policy_names_still_import():
    result = _python(
        "import policy, sys\n"
        "assert 'torch' not in sys.modules\n"
        "from policy import WallOSS, WallOSSConfig, SequenceBuilder, load_policy, train_rvq, PolicyError\n"
        "missing = [n for n in policy.__all__ if not hasattr(policy, n)]\n"
        "assert not missing, missing\n"
        "assert policy.WallOSS is WallOSS and policy.inference.load_policy is load_policy\n"
        "try:\n    policy.no_such_name\nexcept AttributeError:\n    pass\nelse:\n    raise AssertionError\n"
    )
    assert result.returncode == 0, result.stderr
