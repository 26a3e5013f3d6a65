"""`dvrk-sf bench envs --profile`: one step's time split by part of the project (diagrams.benchmarks.step_profile)."""

import json

import pytest

from diagrams.benchmarks.step_profile import DRAKE, step_profile
from diagrams.cli import main
from diagrams.pipeline import make_env


def test_the_split_covers_the_whole_step_and_names_the_parts_that_work():
    env = make_env("psm-reach")
    profile = step_profile(env, 40, seed=0)
    env.close()
    shares = profile["shares"]
    assert sum(shares.values()) == pytest.approx(1.0)
    assert shares["IK (dvrk_drake.ik)"] > 0.01 and shares["safety filter (dvrk_drake.safety)"] > 0.01
    assert shares[DRAKE] > 0.01 and profile["profiled_ms_per_step"] > 0


def test_bench_envs_prints_the_split_with_its_figures(capsys):
    assert (
        main(
            [
                "bench",
                "envs",
                "--tasks",
                "psm-reach",
                "--steps",
                "30",
                "--slow-steps",
                "5",
                "--vector-envs",
                "0",
                "--no-rss",
                "--profile",
                "--json",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "time split of one step" in out and "IK (dvrk_drake.ik)" in out
    figures = json.loads(out.strip().splitlines()[-1])
    assert sum(figures["psm-reach"]["kinematic-profile"].values()) == pytest.approx(1.0)
