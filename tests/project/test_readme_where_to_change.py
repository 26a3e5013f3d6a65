"""Every path and name the README's "Where to change what" table cites exists, so the table cannot rot.

Each backticked item in a row is one of: a path (has a `/` or a file suffix; `<x>` stands for any name in its
folder), a dotted name that must import and resolve (`diagrams.tasks.make_task`), a command (`dvrk-sf ...`,
whose words must be subcommands of the command line), a YAML key (`scenario:`, in a YAML file of the row), or
bare names (`register(Method(...))`) that must be attributes of a Python module the row cites.
"""

import importlib
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
SECTION = "## Where to change what"
IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
DOTTED = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)+")


def table_rows(text: str) -> list[list[str]]:
    """The backticked items of each row of the section's table (header and rule excluded)."""
    section = text[text.index(SECTION) + len(SECTION) :]
    section = section[: section.find("\n## ")] if "\n## " in section else section
    rows = [line for line in section.splitlines() if line.startswith("|")]
    return [re.findall(r"`([^`]+)`", row) for row in rows[2:]]


def is_path(item: str) -> bool:
    return " " not in item and ("/" in item or re.search(r"\.(py|ya?ml|md|json|toml)$", item) is not None)


def path_problem(item: str) -> str | None:
    if "<" in item:  # a placeholder file name: its folder must exist
        folder = ROOT / item[: item.index("<")]
        return None if folder.is_dir() else f"folder of {item} does not exist"
    return None if (ROOT / item).exists() else f"{item} does not exist"


def module_of(path: str) -> str | None:
    """The importable module a cited path names (a .py file or a package folder), else None."""
    candidate = ROOT / path
    if path.endswith(".py"):
        return path[: -len(".py")].replace("/", ".").removesuffix(".__init__")
    if candidate.is_dir() and (candidate / "__init__.py").exists():
        return path.rstrip("/").replace("/", ".")
    return None


def resolve_dotted(name: str) -> str | None:
    """None if `name` imports as a module or resolves as module.attr...; else why not."""
    parts = name.split(".")
    for split in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:split]))
        except ImportError:
            continue
        for attr in parts[split:]:
            if not hasattr(obj, attr):
                return f"{name}: {'.'.join(parts[:split])} has no {attr!r}"
            obj = getattr(obj, attr)
        return None
    return f"{name}: no importable module"


def command_problem(item: str) -> str | None:
    from diagrams.cli import build_parser

    parser = build_parser()
    for word in item.split()[1:]:
        choices = [action.choices for action in parser._actions if hasattr(action.choices, "keys")]
        if not choices:
            return None
        if word not in choices[0]:
            return f"{item}: {word!r} is not a subcommand"
        parser = choices[0][word]
    return None


def row_problems(items: list[str]) -> list[str]:
    problems = []
    paths = [item for item in items if is_path(item)]
    cited = [module_of(path) for path in paths if not path_problem(path)]
    modules = [importlib.import_module(name) for name in cited if name]
    for item in items:
        if is_path(item):
            problem = path_problem(item)
        elif item.startswith("dvrk-sf"):
            problem = command_problem(item)
        elif item.endswith(":"):
            yamls = [ROOT / p for p in paths if p.endswith((".yaml", ".yml")) and (ROOT / p).exists()]
            key = re.compile(rf"^\s*{re.escape(item)}", re.M)
            found = any(key.search(y.read_text()) for y in yamls)
            problem = None if found else f"YAML key {item} is in none of {paths}"
        elif DOTTED.fullmatch(item):
            problem = resolve_dotted(item)
        else:
            names = IDENTIFIER.findall(item)
            missing = [n for n in names if not any(hasattr(m, n) for m in modules)]
            problem = f"{item}: {missing} not in any of {paths}" if missing or not names else None
        if problem:
            problems.append(problem)
    return problems


def test_where_to_change_table_cites_only_what_exists():
    rows = table_rows(README.read_text())
    assert len(rows) >= 10, "the README's 'Where to change what' table is missing or lost rows"
    problems = [problem for items in rows for problem in row_problems(items)]
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize(
    "items",
    [
        ["diagrams/no_such_module.py"],
        ["diagrams/tasks/", "NoSuchTask"],
        ["diagrams.tasks.no_such_function"],
        ["dvrk-sf no-such-command"],
        ["docs/rig.example.yaml", "no_such_key:"],
        ["diagrams/no_such_folder/<x>.py"],
    ],
)
def test_a_stale_citation_is_reported(items):
    assert row_problems(items)
