"""The package's layers, read from the source: which sub-package may import which.

Imports anywhere in a module count (also those inside functions, which are how heavy dependencies are
deferred); only imports under `if TYPE_CHECKING:` are left out, since they never run.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

SOURCE = Path(__file__).resolve().parents[1] / "src" / "secad"
BASE = {"errors", "atomic", "allocator", "shape_field", "layout", "planes", "__init__", "__main__"}
# What each layer may import from the package; the base files may be imported by every layer.
ALLOWED = {
    "base": set(),
    "model": set(),
    "data": set(),
    "train": {"model", "data"},
    "cad": set(),
    "eval": {"cad", "data"},
    "pipeline": {"model", "data", "train", "cad", "eval"},
    "cli": {"data", "train", "pipeline", "eval"},
}
# Libraries a layer must not use: the CAD library runs without torch.
FORBIDDEN_LIBRARIES = {"cad": {"torch"}, "base": {"torch"}}


def layer_of(module: str) -> str:
    parts = module.split(".")
    if len(parts) < 2:
        return "base"
    if parts[1] == "__main__":
        return "cli"
    if parts[1] in BASE:
        return "base"
    return parts[1]


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def imports_of(path: Path, package: str) -> set[str]:
    """The absolute module names a source file of `package` imports, outside `if TYPE_CHECKING:`."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join([*base, node.module] if node.module else base)
            else:
                module = node.module or ""
            found.add(module)
            found.update(f"{module}.{alias.name}" for alias in node.names)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def modules() -> dict[str, set[str]]:
    result = {}
    for path in sorted(SOURCE.rglob("*.py")):
        parts = path.relative_to(SOURCE).with_suffix("").parts
        result[".".join(("secad", *parts))] = imports_of(path, ".".join(("secad", *parts[:-1])))
    return result


MODULES = modules()


def test_the_source_tree_is_read() -> None:
    assert "secad.cad.solid" in MODULES and "secad.pipeline.reconstruct" in MODULES
    assert "secad.cad.brep" in MODULES["secad.cad.solid"] or "secad.cad" in MODULES["secad.cad.solid"]


def violations(module: str, imported: set[str]) -> list[str]:
    """What `module` imports against the layer rules."""
    layer = layer_of(module)
    allowed = ALLOWED[layer] | {layer, "base"}
    wrong = [
        name
        for name in imported
        if name.split(".")[0] == "secad"
        and name != "secad"
        # `from secad import layout` names a base module through the package
        and not (name.count(".") == 1 and (name.split(".")[1] in BASE or name.split(".")[1].startswith("__")))
        and layer_of(name) not in allowed
    ]
    wrong += [name for name in imported if name.split(".")[0] in FORBIDDEN_LIBRARIES.get(layer, set())]
    return sorted(wrong)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_a_module_imports_only_from_the_layers_below(module: str) -> None:
    assert violations(module, MODULES[module]) == []


def test_the_layers_form_no_cycle() -> None:
    """No two sub-packages import each other, directly or through a third."""
    graph = {layer: set(allowed) for layer, allowed in ALLOWED.items()}

    def reaches(start: str, target: str, seen: set[str]) -> bool:
        return any(
            step == target or (step not in seen and reaches(step, target, seen | {step})) for step in graph[start]
        )

    assert [layer for layer in graph if reaches(layer, layer, set())] == []


def module_graph(found: dict[str, set[str]]) -> dict[str, set[str]]:
    """Which source files each source file imports. `from package import module` names the module, not
    the package's __init__ (whose own imports would otherwise seem to come along)."""

    def file_of(name: str) -> str | None:
        return name if name in found else (f"{name}.__init__" if f"{name}.__init__" in found else None)

    graph = {}
    for module, imported in found.items():
        parents = {name.rsplit(".", 1)[0] for name in imported if "." in name and file_of(name) is not None}
        graph[module] = {
            file for name in imported if name not in parents and (file := file_of(name)) not in (None, module)
        }
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The groups of files that import each other, directly or through others (Tarjan's components)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for step in graph.get(node, ()):
            if step not in index:
                visit(step)
                low[node] = min(low[node], low[step])
            elif step in stack:
                low[node] = min(low[node], index[step])
        if low[node] == index[node]:
            group = []
            while True:
                member = stack.pop()
                group.append(member)
                if member == node:
                    break
            if len(group) > 1:
                cycles.append(sorted(group))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return cycles


def test_no_files_import_each_other() -> None:
    """No import circle between two source files, directly or through others, counting the imports
    inside functions too."""
    assert import_cycles(module_graph(MODULES)) == []


def test_a_circle_of_imports_is_found() -> None:
    found = {"secad.a": {"secad.b"}, "secad.b": {"secad.c.x"}, "secad.c.x": {"secad.a"}, "secad.d": {"secad.a"}}
    assert import_cycles(module_graph(found)) == [["secad.a", "secad.b", "secad.c.x"]]


def test_the_rule_catches_a_forbidden_import(tmp_path: Path) -> None:
    """The checker itself: a CAD module that imports torch, or the pipeline in a function, or the
    evaluation relatively, is reported; one that imports only under TYPE_CHECKING is not."""
    source = tmp_path / "bad.py"
    source.write_text(
        "from typing import TYPE_CHECKING\n"
        "from . import curves\n"
        "from ..eval import metrics\n"
        "if TYPE_CHECKING:\n"
        "    from secad.train.finetune import FinetunedState\n"
        "def f():\n"
        "    import torch\n"
        "    from secad.pipeline import batch\n",
        encoding="utf-8",
    )
    found = imports_of(source, "secad.cad")
    assert violations("secad.cad.bad", found) == [
        "secad.eval",
        "secad.eval.metrics",
        "secad.pipeline",
        "secad.pipeline.batch",
        "torch",
    ]
    assert "secad.cad.curves" in found and not any(name.startswith("secad.train") for name in found)


def test_building_the_command_line_imports_no_heavy_library() -> None:
    """`secad --help` and a flag's error answer at once: the parser's modules import no torch,
    OpenCascade, build123d or trimesh (a fresh interpreter, so that no other test's imports count)."""
    probe = (
        "import sys\n"
        "from secad.cli import build_parser\n"
        "build_parser().parse_args(['reconstruct', 'in.ply', '-o', 'out'])\n"
        "print(' '.join(name for name in ('torch', 'OCP', 'build123d', 'trimesh') if name in sys.modules))\n"
    )
    run = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert run.stdout.strip() == ""
