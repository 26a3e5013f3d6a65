"""Experiments: the Table 2 writer, a tiny resumable compare run through the real sweep and CLI, an ablation, and
the pretraining jobs as pipeline requests."""

import csv
import json
import pathlib

import numpy as np
import pytest

from diagrams import experiments
from diagrams.cli import main
from diagrams.experiments.sweep import RESULT_FILE
from diagrams.tasks.registry import get_task
from sf_policy.metrics import summarize


def _run(task, method, scores, steps_each=100):
    scores = [float(s) for s in scores]
    return {
        "task": task,
        "method": method,
        "scores": scores,
        "steps": [steps_each] * len(scores),
        "metrics": summarize(scores, np.full(len(scores), steps_each, dtype=int)).to_dict(),
    }


def _converging_at(episode, budget=30, first=0.0):
    """Scores 0 up to and including `episode` (1-based), then 1, so the forward 10-episode mean first reaches
    0.9 (one failure in ten) at `episode`; the first five scores are `first` (for the jumpstart)."""
    scores = [0.0] * episode + [1.0] * (budget - episode)
    for i in range(min(5, episode - 2)):
        scores[i] = first
    return scores


def test_table_writer_markdown_csv_and_improvement_direction(tmp_path):
    runs = [
        _run("psm-reach", "sf-gpi", _converging_at(3)),
        _run("psm-reach", "sf-gpi", _converging_at(5)),
        _run("psm-reach", "mbpo", _converging_at(20)),
        _run("psm-reach", "mbpo", _converging_at(20)),
        _run("psm-reach", "mbpo-adl", _converging_at(12, first=1.0)),
        _run("psm-reach", "mbpo-adl", _converging_at(12, first=1.0)),
        _run("psm-reach", "combo-adl", [0.0] * 30),  # never converges: censored at the budget
    ]
    summary = experiments.aggregate(runs)
    entry = summary["psm-reach"]
    assert entry["methods"]["sf-gpi"]["convergence_episodes"]["mean"] == 4.0
    assert entry["methods"]["sf-gpi"]["convergence_episodes"]["std"] == pytest.approx(np.std([3, 5], ddof=1))
    assert entry["methods"]["combo-adl"]["converged"] == 0
    # lower is better: strongest baseline = the smallest mean (MBPO+ADL, 12), factor = 12 / 4
    conv = entry["improvement"]["convergence_episodes"]
    assert conv["baseline"] == "mbpo-adl" and conv["factor"] == pytest.approx(3.0) and conv["lower_is_better"]
    data = entry["improvement"]["data_interactions"]
    assert data["baseline"] == "mbpo-adl" and data["factor"] == pytest.approx(1200 / 400)
    # higher is better: strongest baseline = the largest jumpstart (MBPO+ADL: its first episodes succeed)
    jump = entry["improvement"]["jumpstart"]
    ours_jump = entry["methods"]["sf-gpi"]["jumpstart"]["mean"]
    assert jump["baseline"] == "mbpo-adl" and not jump["lower_is_better"]
    assert jump["factor"] == pytest.approx(ours_jump / entry["methods"]["mbpo-adl"]["jumpstart"]["mean"])
    assert jump["factor"] < 1.0  # a baseline that starts better gives a factor below one, not above

    files = experiments.write_table(summary, tmp_path, header="hand-made")
    markdown = files["markdown"].read_text()
    assert (
        "| PSM reach | Conv. (episodes) | 4.0 [3.0, 5.0] | 20.0 [20.0, 20.0] | 12.0 [12.0, 12.0] | "
        "30.0 [30.0, 30.0] (c 1/1) | 3.00 | MBPO+ADL | 5.00 |"
    ) in markdown
    # intervals of the mean over seeds, and whether SF-GPI's interval clears each other method's
    assert entry["methods"]["sf-gpi"]["convergence_episodes"]["interval"] == [3.0, 5.0]
    assert entry["improvement_vs_mbpo"]["convergence_episodes"]["factor"] == pytest.approx(5.0)
    separation = entry["separation"]
    assert separation["mbpo"]["convergence_episodes"] == {"separates": True, "ours_better": True}
    assert separation["mbpo-adl"]["jumpstart"] == {"separates": True, "ours_better": False}
    assert "hand-made" in markdown and "convergence_episode" in markdown
    with open(files["csv"]) as stream:
        rows = list(csv.DictReader(stream))
    assert [r["metric"] for r in rows] == ["convergence_episodes", "data_interactions", "jumpstart"]
    assert float(rows[0]["improvement_factor"]) == pytest.approx(3.0) and rows[0]["versus_baseline"] == "mbpo-adl"
    assert float(rows[1]["sf-gpi_mean"]) == 400.0 and rows[0]["combo-adl_censored"] == "1"
    assert rows[2]["lower_is_better"] == "0"
    assert experiments.headline(summary)["psm-reach"]["mbpo"] == {
        "convergence_episodes": 20.0,
        "data_interactions": 2000.0,
        "jumpstart": 0.0,
        "seeds": 2,
        "censored": 0,
        "convergence_episodes_interval": [20.0, 20.0],
        "data_interactions_interval": [2000.0, 2000.0],
        "jumpstart_interval": [0.0, 0.0],
    }


def test_bad_names_are_refused():
    with pytest.raises(ValueError, match="--tasks: unknown 'psm'"):
        experiments.parse_list("psm", experiments.task_names(), "--tasks")
    with pytest.raises(ValueError, match="profile"):
        experiments.get_profile("fast")
    with pytest.raises(ValueError, match="runs"):
        experiments.aggregate([])
    assert main(["compare", "--methods", "sf-gpi,ppo"]) == 2


TINY = [
    "--tasks",
    "ecm-static",
    "--methods",
    "sf-gpi,mbpo",
    "--seeds",
    "1",
    "--episodes",
    "3",
    "--pretrain-steps",
    "40",
    "--workers",
    "1",
]


def test_tiny_compare_writes_table_curves_and_resumes(tmp_path, capsys, monkeypatch):
    # a smaller ADL set than the quick profile's, to keep the test short
    monkeypatch.setitem(
        experiments.PROFILES, "quick", experiments.get_profile("quick", trials_per_activity=3, gpi_candidates=32)
    )
    out = tmp_path / "run"
    assert main(["compare", *TINY, "--out", str(out), "--json"]) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    headline = json.loads(printed[-1])
    assert set(headline) == {"ecm-static"} and set(headline["ecm-static"]) == {"sf-gpi", "mbpo"}
    for metrics in headline["ecm-static"].values():
        assert {"convergence_episodes", "data_interactions", "jumpstart", "jumpstart_interval"} <= set(metrics)
        assert 1 <= metrics["convergence_episodes"] <= 3 and 0.0 <= metrics["jumpstart"] <= 1.0
        assert metrics["data_interactions"] >= metrics["convergence_episodes"]
    for name in ("table2.md", "table2.csv", "curves-ecm-static.png", "summary.json", "profile.json"):
        assert (out / name).stat().st_size > 0, name
    assert "profile 'quick'" in (out / "table2.md").read_text()
    folders = sorted(p for p in (out / "runs").iterdir() if p.is_dir())
    run_folders = [p for p in folders if not p.name.startswith("pretrain-")]
    assert len(run_folders) == 2 and len(folders) == 3  # and the one pretraining job, in the same sweep
    started = {
        p.name.split("-")[0]: json.loads((p / RESULT_FILE).read_text())["timings"]["started_unix"] for p in folders
    }
    assert started["mbpo"] < started["pretrain"] < started["sf"]  # the long job needing no pretraining first
    config = json.loads((run_folders[0] / "config.json").read_text())
    assert config["versions"]["python"] and "seed" in config["job"]["kwargs"]
    finished = {p.name: json.loads((p / RESULT_FILE).read_text())["timings"]["started_unix"] for p in run_folders}
    assert list((out / "checkpoints").glob("*/sf-modules.pt"))

    assert main(["compare", *TINY, "--out", str(out), "--json"]) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    assert json.loads(printed[-1]) == headline
    assert any("jobs run now: 0, resumed: 2" in line for line in printed)
    assert {
        p.name: json.loads((p / RESULT_FILE).read_text())["timings"]["started_unix"] for p in run_folders
    } == finished


def test_dataset_source_ablation_writes_summary_and_plot(tmp_path, monkeypatch):
    monkeypatch.setitem(
        experiments.PROFILES, "quick", experiments.get_profile("quick", trials_per_activity=2, gpi_candidates=32)
    )
    assert (
        main(
            [
                "ablate",
                "dataset-source",
                "--episodes",
                "1",
                "--pretrain-steps",
                "10",
                "--workers",
                "1",
                "--seeds",
                "1",
                "--out",
                str(tmp_path),
                "--json",
            ]
        )
        == 0
    )
    folder = tmp_path / "dataset-source"
    assert (folder / "dataset-source-psm-reach.png").stat().st_size > 0
    text = (folder / "dataset-source.md").read_text()
    assert "builtin-tool" in text and "egodex-hand" in text
    assert len(list((folder / "egodex").rglob("*.hdf5"))) == experiments.DATASET_SOURCE_ACTIVITIES * 2
    with open(folder / "dataset-source.csv") as stream:
        rows = list(csv.DictReader(stream))
    # the controls are arms of every study, each with the reference's separation from it
    assert [r["variant"] for r in rows] == ["builtin-tool", "egodex-hand", *experiments.ABLATION_CONTROLS]
    assert {r["separates_jumpstart"] for r in rows[1:]} <= {"yes", "no"} and rows[0]["separates_jumpstart"] == ""


def test_recorded_data_study_pretrains_on_the_shipped_human_recordings(tmp_path, monkeypatch):
    monkeypatch.setitem(
        experiments.PROFILES, "quick", experiments.get_profile("quick", trials_per_activity=2, gpi_candidates=32)
    )
    tasks, variants, reference = experiments.study_variants("recorded-data", experiments.get_profile("quick"))
    assert reference == "builtin" and [v.adl for v in variants] == ["builtin", "lasa", "invariants"]
    arguments = ["--episodes", "1", "--pretrain-steps", "10", "--workers", "1", "--seeds", "1"]
    assert main(["ablate", "recorded-data", "--tasks", "psm-reach", *arguments, "--out", str(tmp_path)]) == 0
    with open(tmp_path / "recorded-data" / "recorded-data.csv") as stream:
        rows = list(csv.DictReader(stream))
    assert [r["variant"] for r in rows] == ["builtin", "lasa-3", "invariants", *experiments.ABLATION_CONTROLS]


def test_every_profile_budgets_every_registered_task():
    for profile in experiments.PROFILES.values():
        for task in map(get_task, experiments.task_names()):
            assert profile.episodes_for(task) >= 1 and profile.episodes_for(task, ablation=True) >= 1


def test_pretraining_jobs_are_pipeline_requests_keyed_like_the_cache(tmp_path):
    from diagrams.experiments.sweep import _resolve
    from diagrams.pipeline import PretrainRequest

    profile = experiments.get_profile("quick")
    definition = experiments.pretrain_definition(
        get_task("ecm-static"), ["spoon-pick"], tmp_path / "checkpoints", profile, seed=3
    )
    assert _resolve(definition["function"]) is experiments.pretrain_job
    kwargs = dict(definition["kwargs"])
    out_dir = pathlib.Path(kwargs.pop("out_dir"))
    request = PretrainRequest(**kwargs)
    assert (request.seed, request.data_seed, request.builtin_trials) == (
        3,
        profile.adl_seed,
        profile.trials_per_activity,
    )
    assert request.vision == profile.vision and request.augment == profile.augment_copies
    assert out_dir.parent == tmp_path / "checkpoints" and out_dir.name.endswith(request.key(root=tmp_path))
    assert request.key() != PretrainRequest(**{**kwargs, "seed": 4}).key()


def test_a_moved_run_folder_keeps_the_pretraining_of_data_inside_it(tmp_path):
    from diagrams.experiments.sweep import job_id

    profile = experiments.get_profile("quick")
    ids, folders = [], []
    for root in (tmp_path / "first", tmp_path / "moved"):
        definition = experiments.pretrain_definition(
            get_task("psm-reach"), ["spoon-pick"], root / "checkpoints", profile, adl=f"egodex:{root / 'egodex'}"
        )
        ids.append(job_id(definition, root))
        folders.append(pathlib.Path(definition["kwargs"]["out_dir"]).name)
    assert ids[0] == ids[1] and folders[0] == folders[1]


def test_grasp_tasks_pretrain_on_their_own_set_with_the_grasp_rewards(tmp_path):
    from diagrams.pipeline import PretrainRequest, pretraining_data

    profile = experiments.get_profile("quick")
    gauze, reach = get_task("psm-gauze-retrieve"), get_task("psm-reach")
    human = experiments.method_pretraining("sf-gpi", gauze, 0, tmp_path, profile)["kwargs"]
    control = experiments.method_pretraining("sf-gpi-nonhuman", gauze, 0, tmp_path, profile)["kwargs"]
    paper = experiments.method_pretraining("sf-gpi", reach, 0, tmp_path, profile)["kwargs"]
    assert human["skills"] == ["tong-pick", "place-object"] and human["adl"] == "builtin"
    assert control["adl"] == "nonhuman:pick-place"
    assert paper["skills"] == ["spoon-pick", "fork-spear", "measuring-cup-scoop-pour"]
    request = PretrainRequest(task="psm-gauze-retrieve", skills=("pick-place",), builtin_trials=2, augment=0)
    data = pretraining_data(request)
    assert data.reward_families == ("contact", "path", "speed", "grip", "held")
    transitions = data.by_activity["tong-pick"]
    assert transitions.state.shape[1] == 5 and transitions.action.shape[1] == 4 and transitions.reward.shape[1] == 5
    with pytest.raises(ValueError, match="carry none"):
        pretraining_data(PretrainRequest(task="psm-gauze-retrieve", skills=("spoon-pick",), builtin_trials=2))


def test_module_design_takes_the_modules_of_the_tasks_own_set_on_the_harder_tier():
    profile = experiments.PROFILES["quick"]
    tasks, variants, reference = experiments.study_variants("module-design", profile, tasks=["psm-gauze-retrieve"])
    assert tasks == ["psm-gauze-retrieve"] and reference == "composed"
    assert [(v.label, v.activities, v.grouping) for v in variants] == [
        ("module-tong-pick", ("tong-pick",), "modular"),
        ("module-place-object", ("place-object",), "modular"),
        ("non-modular", ("tong-pick", "place-object"), "pooled"),
        ("composed", ("tong-pick", "place-object"), "modular"),
    ]
    for task in ("psm-gauze-retrieve", "psm-needle-pick", "psm-reach-around"):
        experiments.check_study_tasks("module-design", profile, [task])  # every arm carries the task's channel
    _, paper, _ = experiments.study_variants("module-design", profile, tasks=["psm-reach"])
    assert [v.label for v in paper][:3] == ["module-1", "module-2", "module-3"]
    with pytest.raises(
        ValueError, match="different sets: psm-reach-around 'over-object', psm-needle-pick 'pick-place'"
    ):
        experiments.check_study_tasks("module-design", profile, ["psm-reach-around", "psm-needle-pick"])


def test_a_study_whose_arms_lack_an_adl_channel_is_refused_on_a_grasp_or_obstacle_task_before_it_runs(tmp_path, capsys):
    profile = experiments.PROFILES["quick"]
    experiments.check_study_tasks("module-design", profile, None)  # its own tasks
    with pytest.raises(ValueError, match="'ours' pretrains on spoon-pick.*no grasp channel.*'pick-place'"):
        experiments.check_study_tasks("adl-sets", profile, ["psm-gauze-retrieve"])
    with pytest.raises(ValueError, match="'ours' pretrains on spoon-pick.*no obstacle channel.*'over-object'"):
        experiments.check_study_tasks("adl-sets", profile, ["psm-reach-around"])
    assert main(["ablate", "adl-sets", "--tasks", "psm-needle-pick", "--out", str(tmp_path)]) == 2
    assert "cannot run on 'psm-needle-pick'" in capsys.readouterr().err
    assert main(["ablate", "all", "--tasks", "psm-reach,psm-needle-pick", "--out", str(tmp_path)]) == 2
    assert "map onto different sets" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing pretrained or written


def test_the_fitted_probe_fits_w_on_oracle_episodes_apart_from_the_runs_own(tmp_path):
    from diagrams.experiments.jobs import build_agent
    from diagrams.learners.methods import FITTED_PROBE_EPISODES, FITTED_PROBE_SEED_OFFSET, get_method
    from diagrams.learners.oracles import oracle_transitions
    from diagrams.learners.runner import EPISODE_SEED_STRIDE
    from diagrams.pipeline import PretrainRequest, make_env, pretrain_checkpoint

    for name, data in (("sf-gpi-fitted-probe", "builtin"), ("sf-gpi-nonhuman-fitted-probe", "nonhuman")):
        method = get_method(name)
        assert method.kind == "variant" and "not the method" in method.label and method.pretraining.adl == data
    checkpoint = tmp_path / "modules.pt"
    pretrain_checkpoint(
        PretrainRequest(task="psm-reach", skills=("spoon-pick",), steps=20, builtin_trials=4), checkpoint, resume=False
    )
    env = make_env("psm-reach").unwrapped
    agent, setup = build_agent("sf-gpi-fitted-probe", env.task_entry, env.task_spec, 2, str(checkpoint))
    fit = setup["reward_fit"]
    base = 2 * EPISODE_SEED_STRIDE + FITTED_PROBE_SEED_OFFSET
    assert FITTED_PROBE_SEED_OFFSET > 10_000  # beyond any episode budget the experiments run
    data = oracle_transitions("psm-reach", range(base, base + FITTED_PROBE_EPISODES))
    assert fit["oracle_episodes"] == FITTED_PROBE_EPISODES and fit["oracle_successes"] == FITTED_PROBE_EPISODES
    assert fit["transitions"] == len(data.rewards) and len(fit["r2"]) == agent.bank.count
    assert agent.reward_fixed and not np.allclose(agent.weights, 0.0)


def test_the_goal_probes_are_labelled_variants_run_by_name_only():
    from diagrams.learners.methods import get_method

    for name, data in (("sf-gpi-goal-probe", "builtin"), ("sf-gpi-nonhuman-goal-probe", "nonhuman")):
        method = get_method(name)
        assert method.kind == "variant" and "not the method" in method.label
        assert method.pretraining.reward_families == ("goal-distance",) and method.pretraining.adl == data
        assert name in experiments.METHODS and name not in experiments.DEFAULT_METHODS
    executed_motion = {
        name
        for name in experiments.METHODS
        if name.startswith(("adl-replay", "sac-her-sb3-prior-", "sac-her-sb3-adl-prior", "sac-her-sb3-jump-start"))
        or name == "scripted-high-descend"
    }
    # replay arms, the scripted reference, the prior and jump-start learners: run by name
    assert len(executed_motion) == 23
    assert set(experiments.DEFAULT_METHODS) == set(experiments.METHODS) - executed_motion - {
        "sf-gpi-goal-probe",
        "sf-gpi-nonhuman-goal-probe",
        "sf-gpi-fitted-probe",
        "sf-gpi-nonhuman-fitted-probe",
        "sac-sb3-grasped-starts",  # exploration-aided learners, run by name (tests/diagrams/test_grasped_starts.py)
        "sac-her-sb3-grasped-starts",
        "sf-gpi-fast",  # the method with the fast decision setting (docs/speed-gpi.md), run by name
    }


def test_a_truncated_transitions_file_is_refused_by_name(tmp_path):
    from diagrams.pipeline import load_transitions

    path = tmp_path / "adl-transitions.npz"
    np.savez(path, state=np.zeros((4, 3)))
    path.write_bytes(path.read_bytes()[:40])
    with pytest.raises(ValueError, match="adl-transitions.npz"):
        load_transitions(path)
    with pytest.raises(ValueError, match="no such file"):
        load_transitions(tmp_path / "missing.npz")
