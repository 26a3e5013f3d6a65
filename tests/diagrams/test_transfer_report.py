"""The transfer tables and their declared checks (diagrams.experiments.transfer) on job results written the way
the sweep writes them."""

import json

import pytest

from diagrams.cli import main
from diagrams.experiments.transfer import (
    gate_checks,
    jump_start_checks,
    prior_checks,
    summarize_runs,
    transfer_report,
)


def _job(run_dir, method, seed, scores, convergence, steps, prior=None, task="psm-reach-around"):
    folder = run_dir / "runs" / f"{method}-{task}-seed{seed}"
    folder.mkdir(parents=True)
    value = {
        "task": task,
        "method": method,
        "seed": seed,
        "scores": scores,
        "steps": [10] * len(scores),
        "metrics": {
            "convergence_episode": convergence,
            "converged": convergence < len(scores),
            "data_efficiency": steps,
        },
        **(prior or {}),
    }
    (folder / "result.json").write_text(json.dumps({"value": value}))
    return folder


def test_gate_figures_and_verdict(tmp_path):
    for seed in range(3):
        _job(tmp_path, "adl-replay-ours", seed, [1.0] * 9 + [float(seed > 0)], 1, 30)
        _job(tmp_path, "adl-replay-nonhuman-ours", seed, [1.0, 0.0] * 5, 10, 300)
        _job(tmp_path, "adl-replay-lasa", seed, [1.0] * 10, 1, 30)
        _job(tmp_path, "adl-replay-nonhuman-lasa", seed, [0.0] * 10, 10, 300)
    summary = summarize_runs([*map(_read, (tmp_path / "runs").glob("*/result.json"))])
    ours = summary["psm-reach-around"]["adl-replay-ours"]["success"]
    assert ours["mean"] == pytest.approx((0.9 + 1.0 + 1.0) / 3) and ours["values"] == [0.9, 1.0, 1.0]
    verdict = gate_checks(summary)["psm-reach-around"]
    assert verdict["separates"] is True
    lasa = next(p for p in verdict["pairs"] if p["arm"] == "adl-replay-lasa")
    assert lasa["separates"] and not lasa["counts"]  # flat paths solve the task without a human: never counted


def test_the_gate_does_not_count_an_arm_that_only_ties_its_control(tmp_path):
    for seed in range(3):
        _job(tmp_path, "adl-replay-ours", seed, [1.0, 0.0] * 5, 10, 300)
        _job(tmp_path, "adl-replay-nonhuman-ours", seed, [0.0, 1.0] * 5, 10, 300)
    summary = summarize_runs([*map(_read, (tmp_path / "runs").glob("*/result.json"))])
    assert gate_checks(summary)["psm-reach-around"]["separates"] is False


def test_the_prior_rule_counts_the_collection_and_is_void_without_an_oracle_gain(tmp_path):
    prior = {"prior_episodes": 60, "prior_steps": 5000}
    for seed in range(3):
        _job(tmp_path, "sac-her-sb3", seed, [0.0] * 50 + [1.0] * 250, 220 + seed, 30_000)
        _job(tmp_path, "sac-her-sb3-prior-oracle", seed, [0.0] * 40 + [1.0] * 260, 200 + seed, 28_000, prior)
        _job(tmp_path, "sac-her-sb3-adl-prior-ours", seed, [0.0] * 20 + [1.0] * 280, 80 + seed, 12_000, prior)
    summary = summarize_runs([*map(_read, (tmp_path / "runs").glob("*/result.json"))])["psm-reach-around"]
    assert summary["sac-her-sb3-adl-prior-ours"]["episodes_with_prior"]["mean"] == pytest.approx(141.0)
    assert summary["sac-her-sb3-adl-prior-ours"]["steps_with_prior"]["mean"] == pytest.approx(17_000)
    checks = prior_checks(summary)
    assert checks["void"] is False
    candidate = checks["candidates"]["sac-her-sb3-adl-prior-ours"]
    assert candidate["checks"]["episodes_disjoint_below"]["sac-her-sb3"] is True
    assert candidate["checks"]["with_prior_at_most_none_over_1.5"] is True  # 141 <= 221 / 1.5
    assert candidate["passes"] is None  # the non-human and random controls have not run: no verdict yet
    assert "sac-her-sb3-prior-random" in candidate["missing_controls"]


def test_the_jump_start_rule_reads_env_steps_with_the_guides_and_waits_for_its_controls(tmp_path):
    for seed in range(3):
        _job(tmp_path, "sac-her-sb3", seed, [0.0] * 50 + [1.0] * 250, 220 + seed, 30_000)
        _job(tmp_path, "sac-her-sb3-jump-start-ours", seed, [0.0] * 10 + [1.0] * 290, 90 + seed, 18_000)
    summary = summarize_runs([*map(_read, (tmp_path / "runs").glob("*/result.json"))])["psm-reach-around"]
    candidate = jump_start_checks(summary)["sac-her-sb3-jump-start-ours"]
    assert candidate["checks"]["episodes_disjoint_below"]["sac-her-sb3"] is True
    assert candidate["checks"]["steps_at_most_none_over_1.5"] is True  # 18,001 <= 30,001 / 1.5
    assert candidate["passes"] is None and candidate["missing_controls"] == ["sac-her-sb3-jump-start-nonhuman-ours"]
    _, markdown = transfer_report(tmp_path)
    assert "- jump start on psm-reach-around: sac-her-sb3-jump-start-ours passes: None" in markdown


def test_the_command_prints_the_table_and_refuses_a_folder_that_is_not_a_run(tmp_path, capsys):
    _job(tmp_path, "adl-replay-ours", 0, [1.0, 1.0], 1, 20)
    assert main(["transfer-report", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "| adl-replay-ours | 1 |" in out and (tmp_path / "transfer.json").is_file()
    assert main(["transfer-report", str(tmp_path / "nothing")]) == 2
    _, markdown = transfer_report(tmp_path)
    assert markdown.startswith("# Transfer")


def _read(path):
    return {**json.loads(path.read_text())["value"], "_folder": str(path.parent)}
