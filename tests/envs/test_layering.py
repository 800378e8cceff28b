"""The layers below the agents: ``lazyrl.model`` knows no domain, ``lazyrl.envs`` no agent,
and no module of either is over 400 lines."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import lazyrl

SRC = Path(lazyrl.__file__).parent
ALLOWED = {
    # what each package may import from lazyrl besides itself
    "model": {"lazyrl._validation", "lazyrl.types"},
    "envs": {"lazyrl._validation", "lazyrl.types", "lazyrl.model"},
}


def _lazyrl_imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
    return {name for name in found if name.split(".")[0] == "lazyrl"}


def _modules(package: str) -> list[Path]:
    return sorted((SRC / package).rglob("*.py"))


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_a_package_imports_only_the_layers_below_it(package: str) -> None:
    allowed = ALLOWED[package] | {f"lazyrl.{package}"}
    bad = {
        str(path.relative_to(SRC)): sorted(
            name for name in _lazyrl_imports(path)
            if not any(name == a or name.startswith(a + ".") for a in allowed))
        for path in _modules(package)
    }
    assert {k: v for k, v in bad.items() if v} == {}


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_no_module_is_over_400_lines(package: str) -> None:
    sizes = {str(p.relative_to(SRC)): len(p.read_text(encoding="utf-8").splitlines())
             for p in _modules(package)}
    assert {k: n for k, n in sizes.items() if n > 400} == {}
