"""`dvrk-sf bench surrol`: it refuses an interpreter that cannot run SurRoL by name and with how to install it,
and this project's side of its timing loop gives finite figures. The SurRoL side runs only where
DVRK_SF_SURROL_PYTHON names an interpreter with SurRoL installed (CI has none)."""

from __future__ import annotations

import json
import math
import os
import sys

import pytest

from diagrams.benchmarks.surrol import ProjectSide, interleaved, parse_modes, ratios, summary, surrol_matches
from diagrams.cli import main
from diagrams.tasks.registry import get_task

SURROL_PYTHON = os.environ.get("DVRK_SF_SURROL_PYTHON")


def test_a_missing_interpreter_is_refused_with_how_to_install(capsys):
    assert main(["bench", "surrol"]) == 2
    out = capsys.readouterr().out
    assert "--python is required" in out and "pip install" in out and "Traceback" not in out
    assert main(["bench", "surrol", "--python", "/no/such/python"]) == 2
    assert "--python /no/such/python: no such executable" in capsys.readouterr().out


def test_an_interpreter_without_surrol_is_refused_naming_it(capsys):
    assert main(["bench", "surrol", "--python", sys.executable, "--tasks", "psm-reach"]) == 2
    out = capsys.readouterr().out
    assert "cannot import surrol" in out and "pip install -e SURROL_CHECKOUT" in out and "Traceback" not in out


def test_bad_options_are_refused_before_any_work(capsys):
    assert main(["bench", "surrol", "--modes", "kinematic,dynamic"]) == 2
    assert "--modes: expected a comma-separated list of kinematic, multibody" in capsys.readouterr().out
    assert main(["bench", "surrol", "--seconds", "0"]) == 2
    assert "--seconds: expected a positive number" in capsys.readouterr().out
    assert main(["bench", "surrol", "--rounds", "0"]) == 2
    assert "--rounds: expected an integer >= 1" in capsys.readouterr().out
    assert parse_modes("multibody, kinematic,multibody") == ["multibody", "kinematic"]


def test_the_project_side_gives_finite_figures_in_interleaved_rounds():
    side = ProjectSide(get_task("psm-reach"), "kinematic", seed=0)
    try:
        slices = interleaved({"kinematic": side}, seconds=0.05, rounds=2)["kinematic"]
    finally:
        side.close()
    assert len(slices) == 2 and all(s.steps >= 1 for s in slices)
    figures = summary(slices)
    for name in ("steps_per_s", "steps_per_s_min", "steps_per_s_max", "cpu_s_per_step"):
        assert math.isfinite(figures[name]) and figures[name] > 0
    assert figures["steps_per_s_min"] <= figures["steps_per_s"] <= figures["steps_per_s_max"]
    assert math.isfinite(ratios(slices, slices)["ratio"])


@pytest.mark.skipif(not SURROL_PYTHON, reason="DVRK_SF_SURROL_PYTHON names no interpreter with SurRoL")
def test_side_by_side_with_surrol(capsys):
    command = ["bench", "surrol", "--python", SURROL_PYTHON, "--tasks", "ecm-reach", "--modes", "kinematic"]
    assert main(command + ["--seconds", "0.2", "--rounds", "2", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["ecm-reach"]
    assert figures["surrol-env"] == "ECMReach-v0"
    assert figures["surrol"]["steps_per_s"] > 0 and math.isfinite(figures["kinematic"]["ratio"])


def test_the_matches_are_read_from_each_tasks_registry_entry():
    matches = surrol_matches()
    assert matches["ecm-reach"] == "ECMReach-v0" and matches["psm-reach"] == "NeedleReach-v0"
    assert "psm-reach-around" not in matches  # SurRoL has no such task
