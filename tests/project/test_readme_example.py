"""The README's "Composing a diagram by hand" block runs as written and does what it says."""

import json
import pathlib
import re
import shlex
import signal
import subprocess
import sys

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
HARDWARE_SECTION = "### The same diagram on a (fake) dVRK"


def _example_block(section_title: str = "## Composing a diagram by hand", language: str = "python") -> str:
    text = README.read_text()
    section = text[text.index(section_title) :]
    return re.search(rf"```{language}\n(.*?)```", section, re.S).group(1)


def test_readme_composition_example_descends_the_tip_through_ik_and_safety_filter():
    code = _example_block()
    assert len([line for line in code.splitlines() if line.strip()]) < 20
    namespace = {}
    exec(compile(code, str(README), "exec"), namespace)
    simulator, station, control = namespace["simulator"], namespace["station"], namespace["control"]
    context = simulator.get_context()
    tip = station.X_W_psm_jaw_tip(station.GetMyContextFromRoot(context)).translation()
    # 2 s at 0.1 s per tick, 2 mm down per tick, from the home pose (jaw tip 0.1237 m below the RCM).
    X_W_rcm = station.X_W_psm_rcm
    home_tip_z = X_W_rcm.translation()[2] - 0.1237
    assert abs(tip[2] - (home_tip_z - 0.040)) < 0.004
    np.testing.assert_allclose(tip[:2], X_W_rcm.translation()[:2], atol=1e-4)
    counts = control.safety.intervention_counts(control.safety.GetMyContextFromRoot(context))
    assert sum(counts.values()) == 0, counts


def _free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.mark.realtime
def test_readme_hardware_block_moves_the_fake_psm_through_the_same_diagram(tmp_path):
    """The README's fake-dvrk commands and its hardware block, as written but on free ports (the shipped
    ones may be taken on a shared machine): the fake PSM must follow the descent, without a fault."""
    commands = [line.rstrip(" &") for line in _example_block(HARDWARE_SECTION, "bash").splitlines() if line.strip()]
    code = _example_block(HARDWARE_SECTION)
    shipped = ("48051", "48061", "48053", "48063")
    ports = {port: str(_free_udp_port()) for port in shipped}

    def on_free_ports(text):
        return re.sub("|".join(shipped), lambda match: ports[match.group(0)], text)

    rig = tmp_path / "rig.yaml"
    rig.write_text(on_free_ports((ROOT / "docs/rig.example.yaml").read_text()))
    assert code.count('"docs/rig.example.yaml"') == 1 and len(commands) == 2
    dvrk_sf = pathlib.Path(sys.executable).with_name("dvrk-sf")
    fakes = []
    try:
        for k, command in enumerate(commands):
            words = shlex.split(on_free_ports(command))
            assert words[:2] == ["dvrk-sf", "fake-dvrk"]
            stats = tmp_path / f"fake{k}.json"
            fake = subprocess.Popen(
                [str(dvrk_sf), *words[1:], "--stats", str(stats)],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            fakes.append((fake, stats))
            assert "streaming from" in fake.stdout.readline()  # up before the station looks for it
        namespace = {}
        exec(compile(code.replace('"docs/rig.example.yaml"', repr(str(rig))), str(README), "exec"), namespace)
    finally:
        for fake, _ in fakes:
            fake.send_signal(signal.SIGTERM)
        for fake, _ in fakes:
            fake.communicate(timeout=10)
    psm, ecm = (json.loads(stats.read_text()) for _, stats in fakes)
    assert (psm["arm"], ecm["arm"]) == ("PSM1", "ECM")
    for summary in (psm, ecm):
        assert summary["state"] == "ENABLED" and summary["tracking_faults"] == 0, summary["fault_reasons"]
    # 2 s of 2 mm per 0.1 s tick straight down, from the home pose (straight down the shaft: insertion).
    assert psm["setpoint"][2] > 0.12 + 0.02, psm["setpoint"]
    np.testing.assert_allclose(ecm["setpoint"], [0, 0, 0.12, 0], atol=1e-9)  # held where it was
    simulator, station, control = namespace["simulator"], namespace["station"], namespace["control"]
    context = simulator.get_context()
    measured, _, _ = station.measured_joints(context)
    np.testing.assert_allclose(measured, psm["setpoint"], atol=0.005)
    tip = station.GetOutputPort("psm_measured_cp").Eval(station.GetMyContextFromRoot(context)).translation()
    assert tip[2] < station.X_W_psm_rcm.translation()[2] - 0.12 - 0.02
    counts = control.safety.intervention_counts(context)
    assert counts["fault"] == counts["stale_measurement"] == counts["invalid_command"] == 0, counts


def test_readme_learned_policy_block_adapts_inside_the_diagram(tmp_path, monkeypatch):
    """The README's SF-GPI block as written, in a scratch folder and kept short (fewer built-in trials, 20-step
    episodes): the agent acts and learns only at the policy system's ticks, and its reward weights leave zero."""
    import inspect

    from sf_policy.agents import SFGPIAgent

    code = _example_block("### A learned policy inside the diagram")
    assert code.count("steps=300)") == 1
    code = code.replace("steps=300)", "steps=300, builtin_trials=4)")
    assert code.count('make_task("psm-reach")') == 1
    code = code.replace('make_task("psm-reach")', 'make_task("psm-reach", PsmReachConfig(max_episode_steps=20))')
    code = "from diagrams.tasks import PsmReachConfig\n" + code
    callers = []
    observe = SFGPIAgent.observe

    def noted_observe(self, *transition):
        callers.append({frame.function for frame in inspect.stack()[1:]})
        return observe(self, *transition)

    monkeypatch.setattr(SFGPIAgent, "observe", noted_observe)
    monkeypatch.chdir(tmp_path)
    namespace = {}
    exec(compile(code, str(README), "exec"), namespace)
    agent, results = namespace["agent"], namespace["results"]
    assert len(results) == 3 and agent.total_steps == sum(e.steps for e in results)
    assert callers and all("_tick" in c for c in callers)
    assert np.abs(agent.weights).max() > 0


SB3_SECTION = "### Learning on the envs with stable-baselines3"


def test_readme_hindsight_replay_block_learns_past_the_first_episode():
    """The README's SB3 hindsight-replay block as written, with 2 episodes' steps instead of its budget: SB3's
    HerReplayBuffer refuses to sample before an episode has ended, so the block must wait for one."""
    pytest.importorskip("stable_baselines3")
    code = _example_block(SB3_SECTION)
    budget = re.search(r"total_timesteps=([\d_]+)", code)
    assert budget and int(budget.group(1)) >= 10_000
    namespace = {}
    exec(compile(code.replace(budget.group(0), "total_timesteps=302"), str(README), "exec"), namespace)
    model, env = namespace["model"], namespace["env"]
    assert model.num_timesteps >= 302 and env.spec.max_episode_steps == 300
    assert model._n_updates > 0, "SAC never trained: the block's learning_starts is past its steps"
