"""Composition and running: task Diagrams, gymnasium environments, experiments and the `dvrk-sf` CLI.

Importing it registers every task's gymnasium id (diagrams.tasks.registry registers each id with its task);
``diagrams.ENV_IDS`` is task name -> gymnasium id of every task registered at the moment it is read."""

from diagrams.tasks.registry import env_ids


def __getattr__(name: str):
    # Read live (PEP 562), so a task registered after import is listed too.
    if name == "ENV_IDS":
        return env_ids()
    raise AttributeError(f"module 'diagrams' has no attribute {name!r}")
