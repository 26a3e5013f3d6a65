"""The learning package's tests need no Drake: none of them imports pydrake, dvrk_drake or diagrams."""

import ast
import pathlib

FORBIDDEN = ("pydrake", "dvrk_drake", "diagrams")


def test_sf_policy_tests_import_no_drake():
    offenders = []
    for path in sorted(pathlib.Path(__file__).parent.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom)
                else []
            )
            offenders += [f"{path.name}: {n}" for n in names if n.split(".")[0] in FORBIDDEN]
    assert not offenders, offenders
