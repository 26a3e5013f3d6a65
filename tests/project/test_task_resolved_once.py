"""A task's name is resolved into its registry entry once, where it enters: a sweep job looks up the name its
JSON spec carries, and everything the job runs (env, agent, the methods' task checks) takes that entry."""

from __future__ import annotations

import sys

import pytest

from diagrams.experiments import get_profile
from diagrams.experiments.jobs import method_job, method_pretraining, pretrain_definition, task_config
from diagrams.learners.methods import METHODS
from diagrams.tasks.registry import TASKS, get_task

# The registry and its public name -> entry helpers (diagrams.tasks.default_config, make_task, task_spec): a
# lookup is charged to the module that called them.
NAME_HELPERS = {"diagrams.tasks.registry", "diagrams.tasks", "diagrams.tasks.spec"}


def _inside_the_task_package(module: str) -> bool:
    """Each task's builder looks its own TaskSpec up by its name; those lookups are the task package's."""
    return module == "diagrams.tasks" or module.startswith("diagrams.tasks.")


@pytest.fixture
def lookups(monkeypatch):
    """The module that asked for each lookup of a task name in the registry while the test runs."""
    callers = []
    lookup = TASKS.lookup

    def counted(name):
        frame = sys._getframe(1)
        while frame.f_globals.get("__name__") in NAME_HELPERS:
            frame = frame.f_back
        callers.append(frame.f_globals.get("__name__"))
        return lookup(name)

    monkeypatch.setattr(TASKS, "lookup", counted)
    return callers


@pytest.mark.parametrize("method", ["greedy-z", "scripted-high-descend", "adl-replay"])
def test_a_method_job_looks_its_task_up_once(lookups, method):
    result = method_job(task="psm-reach", method=method, seed=0, episodes=1, mode="kinematic")
    assert result["task"] == "psm-reach" and len(result["scores"]) == 1
    assert [m for m in lookups if not _inside_the_task_package(m)] == ["diagrams.experiments.jobs"]


def test_planning_the_jobs_of_a_resolved_task_looks_no_name_up(lookups, tmp_path):
    profile = get_profile("quick")
    entry = get_task("psm-gauze-retrieve")
    lookups.clear()
    for method in METHODS.values():
        method.runs_on(entry)
        method_pretraining(method.name, entry, 0, tmp_path, profile)
    profile.episodes_for(entry)
    task_config(entry, profile.mode, profile.vision)
    pretrain_definition(entry, ["tong-pick"], tmp_path, profile)
    assert [m for m in lookups if not _inside_the_task_package(m)] == []
