"""The package layering of docs/contracts.md: imports point down only."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
FORBIDDEN = {
    "dvrk_drake": {"torch", "sf_policy", "diagrams"},
    "sf_policy": {"pydrake", "dvrk_drake", "diagrams", "pinocchio", "cv2", "gymnasium"},
}


def _imported_roots(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name.split(".")[0], node.lineno
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module.split(".")[0], node.lineno


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_imports_only_what_it_may(package):
    offences = [
        f"{path.relative_to(ROOT)}:{line} imports {root}"
        for path in sorted((ROOT / package).rglob("*.py"))
        for root, line in _imported_roots(path)
        if root in FORBIDDEN[package]
    ]
    assert not offences, "\n".join(offences)
