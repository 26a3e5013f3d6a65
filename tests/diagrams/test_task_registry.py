"""The task registry: every task declared once, read by every dispatch site; no name dispatch elsewhere."""

from __future__ import annotations

import pathlib
import re
import subprocess
import sys

import gymnasium as gym
import pytest

import diagrams
from diagrams.tasks import registry as task_registry
from diagrams.tasks.registry import TASKS, TaskEntry, get_task, register

DIAGRAMS = pathlib.Path(diagrams.__file__).parent
# The registry itself, and a file being switched to it (DEFAULT_EPISODES; remove it once it reads the registry).
NOT_YET_SWITCHED = {"tasks/registry.py", "commands/demo.py"}


def name_dispatch(text: str) -> list[str]:
    """Comparisons, membership tests and dict keys on a registered task-name literal."""
    names = "|".join(re.escape(name) for name in TASKS)
    literal = rf"""["'](?:{names})["']"""
    patterns = (
        rf"[!=]=\s*{literal}",
        rf"{literal}\s*[!=]=",
        rf"\bin\s*[(\[{{][^)\]}}]*{literal}",
        rf"{literal}\s*:(?!\S)",
    )
    return [match.group(0) for pattern in patterns for match in re.finditer(pattern, text)]


def test_the_dispatch_pattern_finds_what_it_must():
    assert name_dispatch('if task == "psm-reach":') and name_dispatch("name != 'ecm-active'")
    assert name_dispatch('if task in ("ecm-static", "ecm-active"):') and name_dispatch('{"psm-reach": 300}')
    assert not name_dispatch('make_env("ecm-static", "kinematic")') and not name_dispatch('name="psm-reach"')


def test_no_name_dispatch_on_task_strings_outside_the_registry():
    found = {}
    for path in sorted(DIAGRAMS.rglob("*.py")):
        relative = path.relative_to(DIAGRAMS).as_posix()
        if relative not in NOT_YET_SWITCHED and name_dispatch(path.read_text()):
            found[relative] = name_dispatch(path.read_text())
    assert found == {}, f"dispatch on task names outside diagrams/tasks/registry.py: {found}"


def test_every_registered_task_has_its_gym_id_and_the_views_follow_the_table():
    from diagrams.tasks import task_names

    assert task_names() == tuple(TASKS) and task_names()[:3] == ("psm-reach", "ecm-static", "ecm-active")
    assert task_registry.task_names(("paper",)) == ("psm-reach", "ecm-static", "ecm-active")
    for name, entry in TASKS.items():
        assert diagrams.ENV_IDS[name] == entry.env_id and entry.env_id in gym.registry
        assert gym.spec(entry.env_id).max_episode_steps == entry.max_episode_steps


def test_reading_the_registry_imports_no_drake():
    """`import diagrams` registers the gym ids from the table without importing Drake or torch (the task
    package's configs and specs load when first named), so `dvrk-sf --help` and the light commands stay fast."""
    code = "import sys, diagrams; print([m for m in ('pydrake', 'dvrk_drake', 'torch') if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_registration_and_lookup_errors_name_the_field():
    with pytest.raises(ValueError, match="task name: expected one of"):
        get_task("psm-grasp")
    entry = get_task("psm-reach")
    for change, message in (
        (dict(), "registered twice"),
        (dict(name="x", embodiment="arm"), "embodiment"),
        (dict(name="x", tier="bonus"), "tier"),
        (dict(name="x"), "env_id"),
        (dict(name="x", env_id="dvrk/X-v0", fixed_fields=("mode",)), "fixed_fields"),
    ):
        fields = {**entry.__dict__, **change}
        with pytest.raises(ValueError, match=message):
            register(TaskEntry(**fields))
    assert "x" not in TASKS


def test_a_task_registered_later_is_known_to_the_env_and_the_commands():
    from dataclasses import replace

    from diagrams.envs.task_env import DvrkTaskEnv
    from diagrams.tasks import task_names

    late = replace(get_task("psm-reach"), name="psm-reach-late", env_id="dvrk/PsmReachLate-v0")
    task_registry.register(late)
    try:
        assert "psm-reach-late" in task_names()
        assert diagrams.ENV_IDS["psm-reach-late"] == "dvrk/PsmReachLate-v0"
        env = DvrkTaskEnv(task="psm-reach-late")
        observation, _ = env.reset(seed=0)
        assert observation.shape == (3,)
        env.close()
        env = gym.make("dvrk/PsmReachLate-v0")
        assert env.spec.max_episode_steps == late.max_episode_steps and env.unwrapped.task_name == "psm-reach-late"
        env.close()
    finally:
        del TASKS["psm-reach-late"]
        gym.registry.pop("dvrk/PsmReachLate-v0", None)
    assert "psm-reach-late" not in diagrams.ENV_IDS
    with pytest.raises(ValueError, match="task: expected one of"):
        DvrkTaskEnv(task="psm-reach-late")
