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


def _module_name(path: pathlib.Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _project_imports(path: pathlib.Path, modules: set) -> set:
    """The project modules `path` imports anywhere in it (function-local imports included), each resolved to
    the longest module name it names; its own parent packages are left out (importing one's package is no
    circle of its own)."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    targets = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            named = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([node.module] if node.module else []))
            named = [base] + [f"{base}.{alias.name}" for alias in node.names]
        else:
            continue
        for target in named:
            while target and target not in modules:
                target = target.rpartition(".")[0]
            if target and target != name and not name.startswith(target + "."):
                targets.add(target)
    return targets


def _circles(graph: dict) -> list:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(node):
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for successor in graph[node]:
            if successor not in index:
                visit(successor)
                low[node] = min(low[node], low[successor])
            elif successor in on_stack:
                low[node] = min(low[node], index[successor])
        if low[node] == index[node]:
            component = set()
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.add(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


@pytest.mark.parametrize("package", ["dvrk_drake", "sf_policy", "diagrams"])
def test_no_import_circles_even_through_function_local_imports(package):
    paths = sorted((ROOT / package).rglob("*.py"))
    modules = {_module_name(path) for path in paths}
    graph = {_module_name(path): _project_imports(path, modules) for path in paths}
    assert not _circles(graph), f"import circles in {package}: {_circles(graph)}"


def test_the_circle_check_finds_a_circle():
    assert _circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
