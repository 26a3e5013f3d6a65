"""The main job and `dvrk-sf adapt` end to end, at a small pretraining budget."""

import json

import pytest

from diagrams.cli import main


def _last_json(capsys):
    lines = [line for line in capsys.readouterr().out.splitlines() if line.strip()]
    return json.loads(lines[-1])


def test_adapt_prints_per_episode_success_and_a_json_summary(tmp_path, capsys):
    code = main(
        [
            "adapt",
            "--task",
            "psm-reach",
            "--episodes",
            "2",
            "--seed",
            "3",
            "--pretrain-steps",
            "600",
            "--cache",
            str(tmp_path),
            "--json",
            "--trace",
            str(tmp_path / "steps.jsonl"),
        ]
    )
    assert code == 0
    result = _last_json(capsys)
    assert result["task"] == "psm-reach" and len(result["successes"]) == 2
    rows = [json.loads(line) for line in (tmp_path / "steps.jsonl").read_text().splitlines()]
    assert len(rows) == sum(result["steps"])
    for episode, (steps, success) in enumerate(zip(result["steps"], result["successes"])):
        mine = [row for row in rows if row["episode"] == episode]
        assert [row["step"] for row in mine] == list(range(steps))
        assert mine[-1]["terminated"] or mine[-1]["truncated"]
        assert not any(row["terminated"] or row["truncated"] for row in mine[:-1])
        assert any(row["info"]["success"] for row in mine) == bool(success)
        assert all(len(row["observation"]) == 3 and len(row["action"]) == 3 for row in mine)
        assert all(len(row["weight_norms"]) == 3 and 0 <= row["module"] < 3 for row in mine)
    assert rows[-1]["weight_norms"] != [0.0, 0.0, 0.0]  # w_Surg regressed from zero
    assert result["jumpstart"] == pytest.approx(sum(result["scores"][:5]) / len(result["scores"][:5]))
    # w_Surg starts at zero and is regressed within the first episode; the modules make it goal-directed.
    assert result["jumpstart"] >= 0.5
    assert all(steps <= 300 for steps in result["steps"])


def test_adapt_refuses_a_checkpoint_of_another_embodiment(tmp_path, capsys):
    assert (
        main(["adapt", "--task", "psm-reach", "--episodes", "1", "--pretrain-steps", "50", "--cache", str(tmp_path)])
        == 0
    )
    (checkpoint,) = tmp_path.glob("sf-psm-reach-*.pt")
    capsys.readouterr()
    assert main(["adapt", "--task", "ecm-static", "--episodes", "1", "--checkpoint", str(checkpoint)]) == 2
    assert "embodiment" in capsys.readouterr().err


def test_demo_runs_the_controls_and_says_what_the_human_data_bought(tmp_path, capsys):
    code = main(
        [
            "demo",
            "--out",
            str(tmp_path),
            "--tasks",
            "psm-reach",
            "--episodes",
            "2",
            "--seeds",
            "2",
            "--pretrain-steps",
            "200",
            "--json",
        ]
    )
    assert code == 0
    printed = capsys.readouterr().out
    summary = json.loads([line for line in printed.splitlines() if line.strip()][-1])
    assert set(summary["tasks"]) == {"psm-reach"}
    row = summary["tasks"]["psm-reach"]
    assert set(row["methods"]) == {"sf-gpi", "sf-gpi-nonhuman", "greedy-z", "sac-sb3"}
    for method in row["methods"].values():
        assert len(method["scores"]) == 2 and all(len(s) == 2 for s in method["scores"])
    gain = row["human_minus_nonhuman"]
    assert gain["interval"][0] <= gain["mean"] <= gain["interval"][1] and len(gain["per_seed"]) == 2
    assert "human - non-human" in printed
    assert (tmp_path / "learning_curves-psm-reach.png").stat().st_size > 1000
    page = (tmp_path / "psm-reach-episode1.html").read_text()
    assert "<html" in page.lower() and len(page) > 100_000
    assert (
        json.loads((tmp_path / "summary.json").read_text())["tasks"]["psm-reach"]["methods"]["sf-gpi"]["scores"]
        == row["methods"]["sf-gpi"]["scores"]
    )


def test_demo_rejects_unknown_task(capsys):
    assert main(["demo", "--tasks", "psm-reach,juggling"]) == 2
    assert "--tasks" in capsys.readouterr().err


def test_adapt_fixed_reward_probe_keeps_w_at_the_pretrained_weights(tmp_path, capsys):
    common = ["adapt", "--task", "psm-reach", "--episodes", "1", "--pretrain-steps", "50", "--cache", str(tmp_path)]
    trace = tmp_path / "steps.jsonl"
    assert main(common + ["--fixed-reward", "contact", "--trace", str(trace)]) == 0
    norms = {tuple(json.loads(line)["weight_norms"]) for line in trace.read_text().splitlines()}
    assert len(norms) == 1 and next(iter(norms)) != (0.0, 0.0, 0.0)  # the contact weights, never regressed
    capsys.readouterr()
    assert main(common + ["--fixed-reward", "held"]) == 2  # psm-reach's modules have no grasp family
    err = capsys.readouterr().err
    assert "reward_family" in err and "'held'" in err
