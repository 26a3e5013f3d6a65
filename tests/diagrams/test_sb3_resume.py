"""A stable-baselines3 learner run saved every few episodes resumes where it stopped and yields the episodes an
uninterrupted run yields; a state saved by another run, or a file that is not one, is refused by name."""

from __future__ import annotations

from dataclasses import replace

import pytest

from diagrams.tasks import default_config

pytest.importorskip("stable_baselines3", reason="the optional extra sb3 (pip install 'dvrk-sf[sb3]')")

from diagrams.learners.sb3_runner import run_sb3_sac  # noqa: E402

SMALL = {"batch_size": 16, "learning_starts": 20, "buffer_size": 5000, "policy_kwargs": {"net_arch": [16, 16]}}


class Interrupted(Exception):
    pass


def _stop_after(episode: int):
    def on_episode(record):
        if record.episode == episode:
            raise Interrupted

    return on_episode


def _outcomes(records):
    return [(r["episode"], r["score"], r["steps"], round(r["episode_return"], 9)) for r in records]


@pytest.mark.parametrize(
    "task, variant",
    [
        ("psm-reach", {}),
        ("psm-reach", {"her": True, "overrides": {**SMALL, "learning_starts": 40}}),
        ("psm-gauze-retrieve", {"grasped_starts": True}),
        (
            "psm-reach-around",
            {
                "her": True,
                "overrides": {**SMALL, "learning_starts": 100},
                "jump_start": {"kind": "scripted"},
                "max_episode_steps": 100,
            },
        ),
    ],
    ids=["psm-reach", "psm-reach-hindsight", "gauze-grasped-starts", "reach-around-jump-start"],
)
def test_an_interrupted_run_resumes_and_yields_the_uninterrupted_runs_episodes(tmp_path, task, variant):
    variant = dict(variant)
    config = replace(default_config(task), max_episode_steps=variant.pop("max_episode_steps", 40))
    run = dict(seed=1, task_config=config, **{"overrides": SMALL, **variant})
    uninterrupted = run_sb3_sac(task, 4, **run)
    progress = tmp_path / "progress.pt"
    with pytest.raises(Interrupted):  # stopped during episode 3 (index 2): the state after episode 2 is saved
        run_sb3_sac(task, 4, progress_path=progress, progress_every=2, on_episode=_stop_after(2), **run)
    assert progress.exists()
    replayed = []
    resumed = run_sb3_sac(task, 4, progress_path=progress, progress_every=2, on_episode=replayed.append, **run)
    assert _outcomes(resumed) == _outcomes(uninterrupted)
    assert [r.episode for r in replayed] == [0, 1, 2, 3]  # the saved episodes are reported again, then the new


def test_a_state_saved_by_another_run_or_a_foreign_file_is_refused_by_name(tmp_path):
    config = replace(default_config("psm-reach"), max_episode_steps=30)
    progress = tmp_path / "progress.pt"
    with pytest.raises(Interrupted):
        run_sb3_sac(
            "psm-reach",
            3,
            seed=0,
            task_config=config,
            overrides=SMALL,
            progress_path=progress,
            progress_every=1,
            on_episode=_stop_after(1),
        )
    saved = progress.read_bytes()
    with pytest.raises(
        ValueError, match=r"progress\.pt: saved by another run: field 'run\.seed' is 0, this run's is 1"
    ):
        run_sb3_sac("psm-reach", 3, seed=1, task_config=config, overrides=SMALL, progress_path=progress)
    with pytest.raises(ValueError, match=r"field 'run\.hyperparameters'"):
        run_sb3_sac(
            "psm-reach", 3, seed=0, task_config=config, overrides={**SMALL, "batch_size": 8}, progress_path=progress
        )
    assert progress.read_bytes() == saved  # a refused resume leaves the saved state as it was
    progress.write_text("not a saved run")
    with pytest.raises(ValueError, match=r"progress\.pt: not a saved learner run"):
        run_sb3_sac("psm-reach", 3, seed=0, task_config=config, overrides=SMALL, progress_path=progress)
    with pytest.raises(ValueError, match="progress_every: expected a positive integer, got 0"):
        run_sb3_sac("psm-reach", 3, seed=0, task_config=config, progress_path=progress, progress_every=0)


def test_a_compare_job_gives_the_learner_its_work_folder_and_its_run_folder(tmp_path, monkeypatch):
    import diagrams.learners.sb3_runner as sb3_runner
    from diagrams.experiments.jobs import method_job

    given = {}

    def record_progress_path(task, episodes, seed, progress_path=None, policy_path=None, **_):
        given["progress_path"], given["policy_path"] = progress_path, policy_path
        return [
            {"episode": i, "score": 0.0, "success": False, "steps": 5, "episode_return": 0.0, "wall_seconds": 0.1}
            for i in range(episodes)
        ]

    monkeypatch.setattr(sb3_runner, "run_sb3_sac", record_progress_path)
    result = method_job(
        "psm-reach", "sac-sb3", seed=0, episodes=2, work_dir=str(tmp_path / "work"), output_dir=str(tmp_path)
    )
    assert given["progress_path"] == str(tmp_path / "work" / sb3_runner.PROGRESS_FILE)
    assert given["policy_path"] == str(tmp_path / sb3_runner.POLICY_FILE)
    assert result["scores"] == [0.0, 0.0]


def test_a_class_pickled_under_a_moved_module_name_loads_under_its_new_one():
    import pickle

    from diagrams.learners.prior_buffer import PriorMixedHerBuffer
    from diagrams.learners.sb3_runner import MOVED_MODULES, earlier_module_names

    ((old, new),) = [(old, new) for old, new in MOVED_MODULES.items() if new == PriorMixedHerBuffer.__module__]
    saved_before_the_move = pickle.dumps(PriorMixedHerBuffer, protocol=0).replace(new.encode(), old.encode())
    with pytest.raises(ModuleNotFoundError):
        pickle.loads(saved_before_the_move)
    with earlier_module_names():
        assert pickle.loads(saved_before_the_move) is PriorMixedHerBuffer
    with pytest.raises(ModuleNotFoundError):
        pickle.loads(saved_before_the_move)
