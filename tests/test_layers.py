"""The package's folders are its layers, and no module imports a layer above its own.

Bottom to top: the shared modules (``exceptions``, ``_numba``, ``_files``, ``_version``,
``_progress``), ``model``, ``control``, ``sim``, ``viz``, ``studies``, and the command (``cli``).
The package's ``__init__`` is the facade above them all. Every import is checked, including those
inside functions and under ``TYPE_CHECKING``, both statically (the source) and at run time (what
importing a layer loads).
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

import adaptive_ctrl

PACKAGE = Path(adaptive_ctrl.__file__).resolve().parent
ROOT = PACKAGE.parent
LAYERS = ("model", "control", "sim", "viz", "studies")
SHARED = ("exceptions", "_numba", "_files", "_version", "_progress")
RANK = {**dict.fromkeys(SHARED, 0), **{name: i + 1 for i, name in enumerate(LAYERS)}, "cli": 6}
FACADE = 7  # adaptive_ctrl/__init__.py


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)  # __init__.pyi too
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def rank(module: str) -> int:
    """The layer of a module of the package (``adaptive_ctrl.sim.plant`` -> the rank of sim)."""
    parts = module.split(".")
    if parts == ["adaptive_ctrl"]:
        return FACADE
    if parts[1] not in RANK:
        raise AssertionError(f"{module} is in no layer; known: {sorted(RANK)}")
    return RANK[parts[1]]


def imported_modules(module: str, source: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, module of the package) for every import in ``source``, relative ones resolved."""
    package = module if is_package else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            ours = [a.name for a in node.names if a.name.startswith("adaptive_ctrl")]
            found += [(node.lineno, name) for name in ours]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join([*base, *([node.module] if node.module else [])])
            elif node.module and node.module.startswith("adaptive_ctrl"):
                target = node.module
            else:
                continue
            if node.module is None:  # from . import x: x may be a module
                for alias in node.names:
                    candidate = f"{target}.{alias.name}"
                    is_module = importlib.util.find_spec(candidate) is not None
                    found.append((node.lineno, candidate if is_module else target))
            else:
                found.append((node.lineno, target))
    return found


def upward_imports(module: str, source: str, is_package: bool = False) -> list[str]:
    """The imports of ``source`` (the text of ``module``) that reach a layer above its own."""
    own = rank(module)
    return [
        f"{module} line {line} imports {target}"
        for line, target in imported_modules(module, source, is_package)
        if rank(target) > own
    ]


def package_files() -> list[Path]:
    """Every module of the package, and the stubs that list each layer's public names."""
    return sorted([*PACKAGE.rglob("*.py"), *PACKAGE.rglob("*.pyi")])


def test_every_module_sits_in_a_layer():
    """Each file of the package is a shared module, the command, or inside a layer folder."""
    for path in package_files():
        rank(module_name(path))  # raises for a module outside the layers
    folders = {p.name for p in PACKAGE.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert folders == set(LAYERS)


def test_no_module_imports_a_layer_above_its_own():
    problems = []
    for path in package_files():
        if path.parent == PACKAGE and path.stem == "__init__":
            continue
        is_package = path.stem == "__init__"
        problems += upward_imports(module_name(path), path.read_text(), is_package)
    assert problems == []


def test_the_check_sees_an_upward_import():
    """The check itself: imports that go up are reported, sideways and downward ones are not."""
    up = "from ..studies import Study\n\ndef f():\n    from ..sim.results import Result\n"
    assert upward_imports("adaptive_ctrl.model.arm", up) == [
        "adaptive_ctrl.model.arm line 1 imports adaptive_ctrl.studies",
        "adaptive_ctrl.model.arm line 4 imports adaptive_ctrl.sim.results",
    ]
    facade = "from .. import simulate\n"
    assert upward_imports("adaptive_ctrl.model.arm", facade) == [
        "adaptive_ctrl.model.arm line 1 imports adaptive_ctrl"
    ]
    fine = "from ..model.arm import Arm\nfrom .base import Controller\nfrom .. import exceptions\n"
    assert upward_imports("adaptive_ctrl.control.backstepping", fine) == []
    absolute = "import adaptive_ctrl.viz.plotting\n"
    assert upward_imports("adaptive_ctrl.sim.results", absolute) != []


@pytest.mark.parametrize("layer", LAYERS)
def test_using_a_layer_loads_nothing_above_it(layer):
    """At run time, every public name of a layer loads no module of a higher layer."""
    code = (
        "import sys, importlib\n"
        f"layer = importlib.import_module('adaptive_ctrl.{layer}')\n"
        "for name in layer.__all__:\n"
        "    getattr(layer, name)\n"
        "print('\\n'.join(m for m in sys.modules if m.startswith('adaptive_ctrl.')))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    loaded = done.stdout.split()
    assert f"adaptive_ctrl.{layer}" in loaded
    above = [m for m in loaded if rank(m) > RANK[layer]]
    assert above == []


def test_importing_the_package_or_a_layer_loads_no_heavy_library():
    """The names are imported when first used: ``import adaptive_ctrl.sim`` loads no Pinocchio."""
    heavy = ("pinocchio", "numba", "scipy", "pydantic", "matplotlib", "pandas")
    code = (
        "import sys\n"
        f"import adaptive_ctrl, {', '.join(f'adaptive_ctrl.{layer}' for layer in LAYERS)}\n"
        f"print([m for m in {heavy!r} if m in sys.modules])\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


@pytest.mark.parametrize("layer", LAYERS)
def test_each_layer_names_its_public_api(layer):
    """A layer says what it holds, and every name its stub lists exists."""
    module = importlib.import_module(f"adaptive_ctrl.{layer}")
    assert module.__doc__ and len(module.__doc__) > 200
    assert (PACKAGE / layer / "__init__.pyi").exists()
    missing = [name for name in module.__all__ if not hasattr(module, name)]
    assert missing == []
    assert len(module.__all__) >= 5


def test_the_package_exports_each_name_from_its_layer():
    """``adaptive_ctrl.X`` is the very object that its layer exports, for every public name."""
    where = {}
    for layer in LAYERS:
        for name in importlib.import_module(f"adaptive_ctrl.{layer}").__all__:
            where.setdefault(name, layer)
    exceptions = importlib.import_module("adaptive_ctrl.exceptions")
    for name in adaptive_ctrl.__all__:
        value = getattr(adaptive_ctrl, name)
        if hasattr(exceptions, name):
            assert value is getattr(exceptions, name)
            continue
        assert name in where, f"{name} is exported by no layer"
        assert value is getattr(importlib.import_module(f"adaptive_ctrl.{where[name]}"), name)


def test_the_guides_architecture_names_every_module():
    """The guide's architecture section lists each layer folder and every module in it."""
    page = (ROOT / "docs" / "guide" / "architecture.md").read_text()
    section = page.split("# Architecture\n", 1)[1].split("\n## ", 1)[0]
    missing = []
    for path in sorted(PACKAGE.rglob("*.py")):
        relative = path.relative_to(PACKAGE).as_posix()
        if path.name == "__init__.py" and path.parent == PACKAGE:
            continue
        name = relative if path.name != "__init__.py" else f"{path.parent.name}/"
        if path.parent != PACKAGE:
            name = name if path.name == "__init__.py" else path.name
        if not re.search(rf"`{re.escape(name)}`", section):
            missing.append(relative)
    assert missing == []
