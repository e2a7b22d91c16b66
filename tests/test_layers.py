"""The package's layering (README, "Development"): every gap import, inside functions too,
points to the importer's own layer or one below it, and no files import each other in a
circle."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SOURCE = Path(__file__).resolve().parent.parent / "src" / "gap"
# the README's layers, bottom first
LAYERS = (
    ("errors", "env_ids", "files", "stats", "removed_options"),
    ("runs", "scaleout", "envs"),
    ("data", "models", "viz"),
    ("planning", "training"),
    ("rig", "video"),
    ("experiments",),
    ("reproduction",),
    ("commands", "cli"),
)
LAYER_OF = {part: level for level, parts in enumerate(LAYERS) for part in parts}


def module_of(path: Path) -> str:
    parts = list(path.relative_to(SOURCE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def gap_imports(path: Path) -> set[str]:
    """The gap modules (or names in them) that ``path`` imports, anywhere in the file."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names if alias.name.startswith("gap.")}
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("gap."):
            found.add(node.module)
            found |= {f"{node.module}.{alias.name}" for alias in node.names}
    return found


FILES = {module_of(path): path for path in SOURCE.rglob("*.py")}


def layer(module: str) -> int:
    part = module.split(".")[1]
    if part not in LAYER_OF:
        raise AssertionError(f"{module}: the README's layers do not place gap.{part}")
    return LAYER_OF[part]


@pytest.mark.parametrize("module", sorted(m for m in FILES if m != "gap"))
def test_every_import_points_down_the_layers(module):
    upward = [
        target
        for target in gap_imports(FILES[module])
        if target in FILES and layer(target) > layer(module)
    ]
    assert not upward, f"{module} imports up the layers: {', '.join(sorted(upward))}"


def test_no_files_import_each_other_in_a_circle():
    graph = {
        module: {
            target
            for target in gap_imports(path)
            # a package's __init__ that re-exports is reached through its modules
            if target in FILES and target != module and FILES[target].name != "__init__.py"
        }
        for module, path in FILES.items()
    }
    state: dict[str, str] = {}

    def visit(module: str, trail: list[str]) -> None:
        state[module] = "open"
        for target in sorted(graph[module]):
            if state.get(target) == "open":
                circle = trail[trail.index(target) :] + [target]
                raise AssertionError(f"import circle: {' -> '.join(circle)}")
            if target not in state:
                visit(target, [*trail, target])
        state[module] = "done"

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])


def test_the_layer_check_sees_an_upward_import(tmp_path):
    """The checks read real import statements: an import up the layers is caught."""
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from gap.experiments.evaluate import evaluate\n")
    targets = gap_imports(bad)
    assert "gap.experiments.evaluate" in targets
    assert layer("gap.experiments.evaluate") > layer("gap.models.base")
