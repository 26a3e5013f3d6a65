"""A deployed run is one Diagram advanced by its Simulator: the agent is called only by the policy LeafSystem's
ticks and every step record comes from the diagram's end-of-step publish (here `dvrk-sf real` on a simulated
rig, which asks no one anything, and takes a --checkpoint relative to the current folder)."""

import inspect
import json

import numpy as np
import pytest

from diagrams.cli import main as cli_main
from diagrams.real import PsmGraspOptions, RealConfig, RealRun, read_run_log
from diagrams.real.policies import ReachOracle
from dvrk_drake.scenario import DvrkScenario, SimulatedDriver

SIMULATED_RIG = """
scenario:
  driver: !SimulatedDriver {}
psm_grasp: {gauze_count: 1, attempts: 2, max_steps: 40}
seed: 3
fsync: false
"""


def _callers():
    return {frame.function for frame in inspect.stack()[2:]}


def test_the_agent_acts_only_inside_the_diagram_and_records_come_from_its_publish(tmp_path, monkeypatch):
    acting_callers, step_callers = [], []
    act = ReachOracle.act

    def act_and_note_the_caller(self, observation):
        acting_callers.append(_callers())
        return act(self, observation)

    monkeypatch.setattr(ReachOracle, "act", act_and_note_the_caller)
    monkeypatch.setattr("builtins.input", lambda *args: pytest.fail("a simulated rig has no operator to ask"))
    config = RealConfig(
        scenario=DvrkScenario(driver=SimulatedDriver()),
        psm_grasp=PsmGraspOptions(gauze_count=1, attempts=2, max_steps=40),
        fsync=False,
    )
    run = RealRun(config, "psm-reach-grasp", tmp_path, on_step=lambda record: step_callers.append(_callers()))
    summary = run.run()
    assert summary["status"] == "completed" and summary["success_rate"] == 1.0, summary
    assert acting_callers and all("_tick" in callers for callers in acting_callers)
    assert all("_publish" in callers and "AdvanceTo" not in callers for callers in step_callers)
    records = read_run_log(tmp_path / "log.jsonl")
    steps = [r for r in records if r["event"] == "step"]
    assert len(steps) == len(step_callers) and {r["phase"] for r in steps} >= {"policy", "grasp_close"}
    # Each attempt's policy phase ends at the step that came within the grasp distance.
    for attempt in (r for r in records if r["event"] == "attempt"):
        last = [s for s in steps if s["attempt"] == attempt["attempt"] and s["phase"] == "policy"][-1]
        assert last["distance"] < config.psm_grasp.grasp_distance and last["step"] == attempt["steps"]
    prompts = [r for r in records if r["event"] == "prompt_answer"]
    assert prompts and all(r["answer"] == "" for r in prompts)  # the planned position, accepted


def test_real_on_a_simulated_rig_needs_no_terminal_and_reads_checkpoints_from_the_current_folder(
    tmp_path, monkeypatch, capsys
):
    from diagrams.pipeline import PretrainRequest, pretrain_checkpoint

    work, configs = tmp_path / "work", tmp_path / "configs"
    (work / "ck").mkdir(parents=True)
    configs.mkdir()
    pretrain_checkpoint(
        PretrainRequest(task="psm-reach", skills=("spoon-pick",), steps=20, builtin_trials=4),
        work / "ck" / "psm.pt",
        resume=False,
    )
    (configs / "sim.yaml").write_text(SIMULATED_RIG.replace("max_steps: 40", "max_steps: 6"))
    monkeypatch.chdir(work)
    monkeypatch.setattr("builtins.input", lambda *args: (_ for _ in ()).throw(EOFError))  # no terminal
    code = cli_main(
        [
            "real",
            "--config",
            str(configs / "sim.yaml"),
            "psm-reach-grasp",
            "--policy",
            "sf-gpi",
            "--checkpoint",
            "ck/psm.pt",
            "--out",
            str(tmp_path / "run"),
        ]
    )
    assert code == 0, capsys.readouterr()
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["policy"] == "sf-gpi"
    (policy,) = [r for r in read_run_log(tmp_path / "run" / "log.jsonl") if r["event"] == "policy"]
    assert policy["checkpoint"] == str(work / "ck" / "psm.pt")
    assert "[accepted]" in capsys.readouterr().out


@pytest.mark.parametrize("task_name", ["psm-reach", "psm-reach-around"])
def test_the_oracle_inside_the_diagram_runs_the_episodes_the_env_loop_runs(task_name, monkeypatch):
    """The same seeds give the same episodes as the gymnasium loop, the oracle called only by the policy's tick."""
    from diagrams.deployment import SimulatedEpisodes
    from diagrams.learners.oracles import make_oracle, physical_env, run_oracle

    expected = run_oracle(task_name, episodes=3, seed=5)
    task = physical_env(task_name).task
    oracle = make_oracle(task)
    callers = []
    act = oracle.act
    monkeypatch.setattr(oracle, "act", lambda observation: callers.append(_callers()) or act(observation))
    episodes = SimulatedEpisodes(task, oracle)
    got = [episodes.run(5 + i, i) for i in range(3)]
    assert [(e.success, e.steps, e.final_distance) for e in got] == [
        (e.success, e.steps, e.final_distance) for e in expected
    ]
    assert len(callers) >= sum(e.steps for e in got) and all("_tick" in c for c in callers)


@pytest.mark.realtime
def test_oracle_meshcat_runs_at_real_time_and_keeps_the_page_up_until_ctrl_c():
    import signal
    import subprocess
    import sys
    import time

    command = [sys.executable, "-m", "diagrams.cli", "oracle", "--task", "psm-reach", "--episodes", "1", "--meshcat"]
    # Started with SIGINT ignored, as a background job is (and as it inherits from some runners): Ctrl-C must
    # still end the page.
    ignore_sigint = lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)  # noqa: E731
    process = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, preexec_fn=ignore_sigint
    )
    try:
        lines, started = [], None
        for line in process.stdout:
            lines.append(line)
            if line.startswith("Meshcat:"):
                started = time.monotonic()
            if line.startswith("episode 0"):
                elapsed = time.monotonic() - started
            if "Ctrl-C to exit" in line:
                break
        steps = int(next(line for line in lines if line.startswith("episode 0")).split("steps=")[1].split()[0])
        assert elapsed >= 0.9 * steps * 0.1, (elapsed, steps, lines)  # paced to the 0.1 s control period
        time.sleep(1.0)
        assert process.poll() is None, "the page stays up after the last episode"
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=60) == 0  # a loaded machine can take tens of seconds to close the server
    finally:
        if process.poll() is None:
            process.kill()


@pytest.mark.realtime
def test_adapt_meshcat_learns_inside_the_diagram_through_the_reward_port(tmp_path, monkeypatch, capsys):
    from diagrams.pipeline import PretrainRequest, pretrain_checkpoint
    from sf_policy.agents import SFGPIAgent

    checkpoint = tmp_path / "psm.pt"
    pretrain_checkpoint(
        PretrainRequest(task="psm-reach", skills=("spoon-pick",), steps=20, builtin_trials=4), checkpoint, resume=False
    )
    (tmp_path / "short.yaml").write_text("max_episode_steps: 8\n")
    callers, agents = [], []
    act, observe = SFGPIAgent.act, SFGPIAgent.observe

    def noted_act(self, observation):
        callers.append(_callers())
        agents.append(self)
        return act(self, observation)

    def noted_observe(self, *transition):
        callers.append(_callers())
        return observe(self, *transition)

    monkeypatch.setattr(SFGPIAgent, "act", noted_act)
    monkeypatch.setattr(SFGPIAgent, "observe", noted_observe)
    trace = tmp_path / "steps.jsonl"
    arguments = ["adapt", "--task", "psm-reach", "--checkpoint", str(checkpoint), "--episodes", "2", "--meshcat"]
    arguments += ["--task-config", str(tmp_path / "short.yaml"), "--trace", str(trace), "--json"]
    assert cli_main(arguments) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["steps"] == [8, 8]
    assert callers and all("_tick" in c for c in callers), "the agent acts and learns only at the policy's ticks"
    assert agents[-1].total_steps == 16, "every transition handed over through the reward port"
    assert np.any(agents[-1].weights != 0), "w_Surg regressed from the rewards"
    rows = [json.loads(line) for line in trace.read_text().splitlines()]
    assert len(rows) == 16 and rows[7]["truncated"] and not rows[6]["truncated"]


def test_a_saved_sb3_policy_runs_inside_the_diagram_the_episodes_the_env_gives(tmp_path):
    """`evaluate_sb3_policy` deploys the policy in the task's diagram; its episodes are the normalised env's."""
    pytest.importorskip("stable_baselines3")
    from dataclasses import replace

    from stable_baselines3 import SAC

    from diagrams.deployment import NormalizedEnvPolicy, SimulatedEpisodes
    from diagrams.learners.runner import EPISODE_SEED_STRIDE
    from diagrams.learners.sb3_runner import make_env, run_sb3_sac
    from diagrams.tasks import default_config

    path = tmp_path / "sb3-policy.zip"
    config = replace(default_config("psm-reach"), max_episode_steps=12)
    small = {"batch_size": 16, "learning_starts": 20, "buffer_size": 5000, "policy_kwargs": {"net_arch": [16, 16]}}
    run_sb3_sac("psm-reach", 2, seed=0, task_config=config, overrides=small, policy_path=path)
    env = make_env("psm-reach", None, config)
    model = SAC.load(path, env=env, device="cpu", custom_objects={"buffer_size": 1})
    looped = []
    for i in range(2):
        observation, _ = env.reset(seed=97 * EPISODE_SEED_STRIDE + i)
        done = False
        while not done:
            action, _ = model.predict(observation, deterministic=True)
            observation, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        looped.append(info["distance"])
    deployed_env = make_env("psm-reach", None, config)
    policy = NormalizedEnvPolicy(model.predict, deployed_env)
    callers = []
    act = policy.act
    policy.act = lambda observation: callers.append(_callers()) or act(observation)
    runner = SimulatedEpisodes(deployed_env.unwrapped.task, policy)
    deployed = [runner.run(97 * EPISODE_SEED_STRIDE + i, i).final_distance for i in range(2)]
    assert deployed == looped
    assert callers and all("_tick" in c for c in callers)


class StraightAtTheGoal:
    """Steps straight at the goal (into psm-reach-around's wall) and keeps the rewards it is handed."""

    def __init__(self, bound):
        self.bound, self.rewards = bound, []

    def reset(self, seed=None):
        pass

    def act(self, observation):
        return np.clip(-np.asarray(observation[:3]), -self.bound, self.bound)

    def observe(self, observation, action, reward, next_observation, terminated, truncated):
        self.rewards.append(reward)


def test_an_agent_learning_inside_the_diagram_is_handed_the_env_reward_with_the_absorbing_failure_charge():
    from diagrams.deployment import SimulatedEpisodes
    from diagrams.tasks import make_task

    task = make_task("psm-reach-around")
    agent = StraightAtTheGoal(task.config.step_bound)
    records = []
    episodes = SimulatedEpisodes(task, agent, learn_online=True, on_step=records.append)
    results = [episodes.run(seed) for seed in range(3)]
    assert not any(result.success for result in results), "the straight path was meant to touch the wall"
    failing = [record for record in records if record["info"]["failure_steps_left"] > 0]
    assert failing, "no episode ended on the wall"
    # The failing step charges the rest of the episode: far below one step's reward.
    assert all(record["reward"] < -5.0 for record in failing)
    assert agent.rewards == [record["reward"] for record in records]
