"""The architecture's rules, checked on the source: layer dependencies, module and function sizes.

* Dependencies run one way: ``cli -> inference -> models -> pgm`` (a package imports only
  packages below it; ``bench`` and ``experiments`` sit on top and may import anything).
* No module over :data:`MAX_MODULE_LINES` lines and no function over :data:`MAX_FUNCTION_LINES`
  (docstrings included), tests and notebooks aside.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ["pgm", "models", "inference", "cli"]
PACKAGES = LAYERS + ["bench", "experiments"]
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 60


def sources(packages=PACKAGES) -> list[Path]:
    return sorted(p for pkg in packages for p in (ROOT / pkg).rglob("*.py")
                  if "__pycache__" not in p.parts)


def imported_packages(tree: ast.AST) -> set[str]:
    """The top-level names of every absolute import in a module."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("path", sources(LAYERS), ids=lambda p: str(p.relative_to(ROOT)))
def test_layers_import_only_what_lies_below(path):
    package = path.relative_to(ROOT).parts[0]
    above = set(LAYERS[LAYERS.index(package) + 1:])
    tree = ast.parse(path.read_text(encoding="utf-8"))
    wrong = imported_packages(tree) & above
    assert not wrong, f"{package} must not import {sorted(wrong)} (cli -> inference -> models " \
                      f"-> pgm)"


@pytest.mark.parametrize("path", sources(), ids=lambda p: str(p.relative_to(ROOT)))
def test_modules_and_functions_are_small(path):
    text = path.read_text(encoding="utf-8")
    n = len(text.splitlines())
    assert n <= MAX_MODULE_LINES, f"{n} lines: split the module"
    long = [f"{node.name} ({node.end_lineno - node.lineno + 1} lines, line {node.lineno})"
            for node in ast.walk(ast.parse(text))
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
            and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES]
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines: {long}"
