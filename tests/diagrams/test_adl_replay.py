"""Human motion executed on the robot (diagrams.learners.adl_replay): replay and the scripted reference on the real
task envs, data refused by name, the prior collected in the learner's own env, and SB3 SAC+HER learning with
half of every batch from that prior (diagrams.learners.prior_buffer), resumable like the plain learner."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from diagrams.learners.adl_replay import ReplayData, prior_episodes, replay_agent, scripted_agent
from diagrams.learners.runner import run_episodes
from diagrams.pipeline import make_env
from diagrams.tasks import default_config
from dvrk_drake import plant as plant_module

OURS = ReplayData("builtin", ("spoon-pick", "fork-spear", "measuring-cup-scoop-pour"))


@pytest.fixture(scope="module")
def reach_around():
    env = make_env("psm-reach-around")
    yield env
    env.close()


def test_replayed_trials_and_the_scripted_path_reach_the_goal_over_the_wall(reach_around):
    task, spec = reach_around.unwrapped.task_entry, reach_around.unwrapped.task_spec
    agent, stats = replay_agent(task, spec, 0, ReplayData())  # the task's own over-object set
    assert stats["replay_data"]["activities"] and stats["replay_trials"] > 0
    replayed = run_episodes(reach_around, agent, spec, 4, seed=0, learn=False)
    scripted = run_episodes(reach_around, scripted_agent(task, spec, 0), spec, 4, seed=0, learn=False)
    assert sum(r.success for r in scripted) == 4
    assert sum(r.success for r in replayed) >= 2  # a replay is not a controller; most arrive


def test_the_same_seed_replays_the_same_episodes(reach_around):
    task, spec = reach_around.unwrapped.task_entry, reach_around.unwrapped.task_spec
    runs = [
        run_episodes(reach_around, replay_agent(task, spec, 0, OURS)[0], spec, 2, seed=3, learn=False) for _ in range(2)
    ]
    assert [(r.steps, r.episode_return) for r in runs[0]] == [(r.steps, r.episode_return) for r in runs[1]]


def test_a_grasp_task_refuses_trials_without_a_grasp_channel_and_replays_those_with_one():
    env = make_env("psm-gauze-retrieve", config=replace(default_config("psm-gauze-retrieve"), max_episode_steps=150))
    task, spec = env.unwrapped.task_entry, env.unwrapped.task_spec
    with pytest.raises(ValueError, match="no grasp channel"):
        replay_agent(task, spec, 0, OURS)
    agent, _ = replay_agent(task, spec, 0, ReplayData())  # the pick-place set
    records = run_episodes(env, agent, spec, 3, seed=0, learn=False)
    scripted = run_episodes(env, scripted_agent(task, spec, 0), spec, 2, seed=0, learn=False)
    env.close()
    assert sum(r.success for r in scripted) == 2
    assert sum(r.success for r in records) >= 1


def test_the_prior_is_collected_in_the_learners_env_on_seeds_of_its_own():
    from diagrams.learners.sb3_runner import make_env as learner_env

    env = learner_env("psm-reach-around", None, goal_conditioned=True)
    prior = prior_episodes(env, "replay", seed=0, data=OURS, transitions=120)
    again = prior_episodes(env, "replay", seed=0, data=OURS, transitions=120)
    random_prior = prior_episodes(env, "random", seed=0, transitions=50)
    env.close()
    assert prior.transitions == 120 == sum(len(rows) for rows in prior.episodes)
    observation, _, action, reward, done, info = prior.episodes[0][0]
    assert set(observation) == {"observation", "achieved_goal", "desired_goal"}
    assert np.abs(action).max() <= 1.0 and reward in (-1.0, 0.0) or reward < 0
    last = prior.episodes[-1][-1]
    assert last[4]  # every stored episode ends, the cut one as a time limit
    assert [len(rows) for rows in again.episodes] == [len(rows) for rows in prior.episodes]
    assert random_prior.transitions == 50
    with pytest.raises(ValueError, match="prior kind"):
        prior_episodes(env, "teleport", seed=0)


pytest.importorskip("stable_baselines3", reason="the optional extra sb3 (pip install 'dvrk-sf[sb3]')")

SMALL = {"batch_size": 16, "learning_starts": 40, "buffer_size": 5000, "policy_kwargs": {"net_arch": [16, 16]}}


def test_half_of_every_batch_comes_from_the_prior():
    from stable_baselines3 import SAC

    from diagrams.learners.prior_buffer import PriorMixedHerBuffer
    from diagrams.learners.sb3_runner import HER_HYPERPARAMETERS
    from diagrams.learners.sb3_runner import make_env as learner_env

    config = replace(default_config("psm-reach-around"), max_episode_steps=30)
    env = learner_env("psm-reach-around", 0, config, goal_conditioned=True)
    collector = learner_env("psm-reach-around", None, config, goal_conditioned=True)
    prior = prior_episodes(collector, "scripted", seed=0, transitions=60)
    collector.close()
    model = SAC(
        "MultiInputPolicy",
        env,
        seed=0,
        device="cpu",
        replay_buffer_class=PriorMixedHerBuffer,
        replay_buffer_kwargs=dict(HER_HYPERPARAMETERS),
        **{**SMALL, "learning_starts": 10_000},
    )
    buffer = model.replay_buffer
    with pytest.raises(RuntimeError, match="no prior"):
        buffer.sample(8)
    buffer.attach_prior(prior)
    model.learn(total_timesteps=40)  # one own episode stored, no training yet
    batch = buffer.sample(64)
    prior_actions = {tuple(np.round(row[2], 6)) for rows in prior.episodes for row in rows}
    from_prior = [tuple(np.round(a, 6)) in prior_actions for a in batch.actions.numpy()]
    assert sum(from_prior[32:]) == 32 and sum(from_prior[:32]) < 8
    env.close()


def test_a_learner_with_a_prior_records_its_cost_and_resumes_to_the_same_episodes(tmp_path):
    from diagrams.learners.sb3_runner import run_sb3_sac

    config = replace(default_config("psm-reach-around"), max_episode_steps=40)
    prior = {"kind": "replay", "data": OURS, "transitions": 80}
    run = dict(seed=1, task_config=config, overrides=SMALL, her=True, prior=prior)
    stats = {}
    uninterrupted = run_sb3_sac("psm-reach-around", 3, stats=stats, **run)
    assert stats["prior_steps"] == 80 and stats["prior_episodes"] >= 1

    class Interrupted(Exception):
        pass

    def stop(record):
        if record.episode == 2:
            raise Interrupted

    progress = tmp_path / "progress.pt"
    with pytest.raises(Interrupted):
        run_sb3_sac("psm-reach-around", 3, progress_path=progress, progress_every=1, on_episode=stop, **run)
    resumed_stats = {}
    resumed = run_sb3_sac("psm-reach-around", 3, progress_path=progress, progress_every=1, stats=resumed_stats, **run)
    outcome = lambda records: [(r["score"], r["steps"], round(r["episode_return"], 9)) for r in records]  # noqa: E731
    assert outcome(resumed) == outcome(uninterrupted)
    assert resumed_stats == stats
    with pytest.raises(ValueError, match="her=True"):
        run_sb3_sac("psm-reach-around", 1, seed=0, task_config=config, overrides=SMALL, prior=prior)


def test_compare_refuses_a_data_choice_no_method_uses(capsys):
    from diagrams.cli import main

    assert main(["compare", "--tasks", "psm-reach-around", "--methods", "greedy-z", "--adl", "lasa"]) == 2
    assert "none of the methods" in capsys.readouterr().err
    assert main(["compare", "--tasks", "psm-reach-around", "--methods", "adl-replay", "--adl", "nowhere"]) == 2
    assert "--adl" in capsys.readouterr().err


def test_compare_gives_the_runs_data_to_the_arms_that_follow_it_and_runs_multibody(tmp_path):
    from diagrams.cli import main

    out = tmp_path / "run"
    arguments = [
        "compare",
        "--tasks",
        "psm-reach-around",
        "--methods",
        "adl-replay,adl-replay-ours",
        "--episodes",
        "1",
        "--seeds",
        "1",
        "--workers",
        "1",
        "--mode",
        "multibody",
        "--skills",
        "hammer",
        "--out",
        str(out),
    ]
    assert main(arguments) == 0
    results = {
        p.parent.name.split("-psm")[0]: json.loads(p.read_text())["value"] for p in out.glob("runs/*/result.json")
    }
    assert results["adl-replay"]["replay_data"]["activities"] == ["hammer"]  # follows --skills
    assert results["adl-replay-ours"]["replay_data"]["activities"] == list(OURS.activities)  # named data: fixed
    configs = [json.loads(p.read_text())["job"]["kwargs"] for p in out.glob("runs/*/config.json")]
    assert {c["mode"] for c in configs} == {"multibody"}


def test_a_multibody_step_the_contact_solver_cannot_take_ends_the_episode_with_its_reason(monkeypatch):
    # Replayed in bound, this trial reaches a step SAP stalls on at t = 7.78 s (found while writing the
    # multibody gate), which only the largest nudge takes: without nudges the env must end the episode there
    # and reset cleanly, not raise from step().
    monkeypatch.setattr(plant_module, "SAP_NUDGES", ())
    env = make_env("psm-reach-around", mode="multibody")
    spec = env.unwrapped.task_spec
    agent, _ = replay_agent(env.unwrapped.task_entry, spec, 0, ReplayData("builtin", ("hammer",)))
    observation, _ = env.reset(seed=0)
    agent.reset(seed=0)
    for _ in range(spec.max_episode_steps):
        observation, reward, terminated, truncated, info = env.step(agent.act(observation))
        if terminated or truncated:
            break
    assert truncated and not terminated and not info["success"]
    assert "failed to converge" in info["solver_failure"] and np.isfinite(reward)
    with pytest.raises(RuntimeError, match="episode is over"):
        env.step(np.zeros(spec.action_dim))
    observation, _ = env.reset(seed=1)
    env.step(np.zeros(spec.action_dim))  # a clean episode after the failed one
    from diagrams.learners.runner import run_episode

    record = run_episode(env, agent, spec, seed=0, learn=False)  # the experiments' record says why it ended
    assert record.solver_failure and not record.success
    env.close()


def test_the_deployed_diagram_ends_such_an_episode_the_same_way(monkeypatch):
    from diagrams.deployment import SimulatedEpisodes

    monkeypatch.setattr(plant_module, "SAP_NUDGES", ())

    env = make_env("psm-reach-around", mode="multibody")
    spec = env.unwrapped.task_spec
    agent, _ = replay_agent(env.unwrapped.task_entry, spec, 0, ReplayData("builtin", ("hammer",)))
    episodes = SimulatedEpisodes(env.unwrapped.task, agent)
    failed = episodes.run(seed=0)
    assert failed.solver_failure and not failed.success and failed.steps > 0
    assert failed.episode_record(0).solver_failure
    assert not episodes.run(seed=1, episode=1).solver_failure  # the next episode starts clean
    env.close()


def test_the_runs_data_replace_the_human_pretraining_and_the_non_human_control_is_matched_to_them(tmp_path):
    from diagrams.experiments import get_profile
    from diagrams.experiments.jobs import method_pretraining
    from diagrams.tasks.registry import get_task
    from sf_policy.adl import load_adl

    profile = get_profile("quick")
    reach = get_task("psm-reach")
    human = method_pretraining("sf-gpi", reach, 0, tmp_path, profile, adl="lasa", skills=("Angle",))
    control = method_pretraining("sf-gpi-nonhuman", reach, 0, tmp_path, profile, adl="lasa", skills=("Angle",))
    default = method_pretraining("sf-gpi-nonhuman", reach, 0, tmp_path, profile)
    assert (human["kwargs"]["adl"], list(human["kwargs"]["skills"])) == ("lasa", ["Angle"])
    assert control["kwargs"]["adl"] == "nonhuman:lasa#Angle" and default["kwargs"]["adl"] == "nonhuman:ours"
    matched = load_adl(control["kwargs"]["adl"])
    assert len(matched.all_trials()) == len(load_adl("lasa").subset(["Angle"]).all_trials())
    with pytest.raises(ValueError, match="matched to human data"):
        load_adl("nonhuman:nonhuman:ours")


@pytest.mark.parametrize("method", ["sac-her-sb3-prior-random", "sac-her-sb3-adl-prior-ours"])
def test_a_prior_learners_job_reports_what_its_prior_cost(method, monkeypatch):
    import diagrams.learners.adl_replay
    from diagrams.experiments.jobs import method_job

    monkeypatch.setattr(diagrams.learners.adl_replay, "PRIOR_TRANSITIONS", 60)
    result = method_job("psm-reach-around", method, seed=0, episodes=1)
    assert result["prior_steps"] == 60 and result["prior_episodes"] >= 1 and len(result["scores"]) == 1


def test_the_largest_nudge_takes_the_step_a_joint_resting_on_its_limit_stalls_on():
    # The same trial: pitch and wrist yaw rest on their limits when SAP stalls; nudges of up to 1e-6 do not
    # take that step, 1e-5 does, and the episode runs to its end.
    env = make_env("psm-reach-around", mode="multibody")
    spec = env.unwrapped.task_spec
    agent, _ = replay_agent(env.unwrapped.task_entry, spec, 0, ReplayData("builtin", ("hammer",)))
    observation, _ = env.reset(seed=0)
    agent.reset(seed=0)
    for steps in range(1, spec.max_episode_steps + 1):
        observation, reward, terminated, truncated, info = env.step(agent.act(observation))
        if terminated or truncated:
            break
    assert "solver_failure" not in info and steps > 78
    assert env.unwrapped.task.solver_nudges >= 1
    env.close()
