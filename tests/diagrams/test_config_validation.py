"""Bad configuration values are refused at load, before any arm is enabled, with an error that names the
file, the field, the value and what was expected; and the policy system holds on bad numbers."""

import dataclasses

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from diagrams.cli import main as cli_main
from diagrams.policy_system import AgentPolicySystem
from diagrams.real import RealConfig
from diagrams.tasks import EcmTrackConfig, PsmReachConfig
from diagrams.tasks.spec import task_spec
from dvrk_drake.yaml_config import load_typed

# (YAML text, the field the error must name, a word of what was expected)
REAL_CONFIG_ERRORS = [
    ("scenario: {driver: !CrtkDriver {psm: {max_step: [.nan]}}}\n", "driver.psm.max_step", "finite"),
    (
        "scenario: {driver: !CrtkDriver {psm: {max_step: [1, 1, 1, 1, 1, 1, 1]}}}\n",
        "driver.psm.max_step",
        "PID tolerance",
    ),
    ("scenario: {driver: !CrtkDriver {servo_period: .inf}}\n", "driver.servo_period", "finite"),
    ("scenario: {driver: !CrtkDriver {servo_period: .nan}}\n", "driver.servo_period", "finite"),
    ("scenario: {timing: {measurement_timeout: 0.001}}\n", "timing.measurement_timeout", "servo_period"),
    ("scenario: {timing: {measurement_timeout: .inf}}\n", "timing.measurement_timeout", "finite"),
    ("scenario: {timing: {control_period: .inf}}\n", "timing.control_period", "finite"),
    ("scenario: {timing: {ik_tick_offset: 0.06}}\n", "ik_tick_offset", "0 < ik < filter"),
    ("scenario: {driver: !CrtkDriver {stale_stop_fraction: 2.0}}\n", "driver.stale_stop_fraction", "[0.001, 1]"),
    ("scenario: {driver: !CrtkDriver {max_clock_lead: -1}}\n", "driver.max_clock_lead", "finite"),
    ("scenario: {driver: !CrtkDriver {connect_timeout: .inf}}\n", "driver.connect_timeout", "finite"),
    ("scenario: {driver: !CrtkDriver {psm: {streamer_address: 'localhost:99999'}}}\n", "streamer_address", "HOST:PORT"),
    ("scenario: {driver: !CrtkDriver {psm: {port: 70000}}}\n", "driver.psm.port", "65535"),
    ("scenario: {driver: !Robot {}}\n", "scenario.driver", "Robot"),
    ("scenario: {driver: !CrtkDriver {ecm: {enabled: false}}}\n", "driver.psm.streamer_address", "required"),
    ("scenario: {camera: {enabled: true, fov_y: 4.0}}\n", "camera.fov_y", "rad"),
    ("scenario: {plant: {psm_mount: {xyz: [0, 0, .nan], rpy_deg: [0, 0, 0]}}}\n", "psm_mount", "finite"),
    ("realtime_rate: .inf\n", "realtime_rate", "finite"),
    ("realtime_rate: 0\n", "realtime_rate", "finite"),
    ("seed: -1\n", "seed", "integer"),
    ("psm_grasp: {gauze_z: .nan}\n", "psm_grasp.gauze_z", "m"),
    ("psm_grasp: {gauze_z: 1.0e+6}\n", "psm_grasp.gauze_z", "m"),
    ("psm_grasp: {tool_yaw: .nan}\n", "psm_grasp.tool_yaw", "rad"),
    ("psm_grasp: {tool_yaw: 7.0}\n", "psm_grasp.tool_yaw", "rad"),
    ("psm_grasp: {step_bound: 0.5}\n", "psm_grasp.step_bound", "m per step"),
    ("psm_grasp: {start_noise: .nan}\n", "psm_grasp.start_noise", "m"),
    ("psm_grasp: {goal_height: .inf}\n", "psm_grasp.goal_height", "m"),
    ("psm_grasp: {jaw_open: .nan}\n", "psm_grasp.jaw_open", "jaw angle"),
    ("psm_grasp: {attempts: 100000000}\n", "psm_grasp.attempts", "integer"),
    ("psm_grasp: {gauze_area: [0, 1, 0, .nan]}\n", "psm_grasp.gauze_area", "x_min"),
    ("psm_grasp: {start_tip_xyz: [0.5, 0, 1.0e+9]}\n", "psm_grasp.start_tip_xyz", "3 numbers"),
    ("ecm_localize: {start_ecm_q: [3.0, 0, 0.12, 0]}\n", "ecm_localize.start_ecm_q", "limits"),
    ("ecm_localize: {start_offset: .nan}\n", "ecm_localize.start_offset", "rad"),
    ("ecm_localize: {success_threshold: .inf}\n", "ecm_localize.success_threshold", "px"),
    ("ecm_track: {steps: 0}\n", "ecm_track.steps", "integer"),
    ("policy: {gain: .nan}\n", "policy.gain", "finite"),
    ("policy: {kind: oracle\n  gain: 1\n", "line 2", "YAML"),
]


@pytest.mark.parametrize("text, field, expected", REAL_CONFIG_ERRORS)
def test_dvrk_sf_real_refuses_a_bad_value_naming_file_field_and_expectation(tmp_path, capsys, text, field, expected):
    path = tmp_path / "lab.yaml"
    path.write_text(text)
    out = tmp_path / "run"
    assert cli_main(["real", "--config", str(path), "psm-reach-grasp", "--out", str(out)]) == 2
    error = capsys.readouterr().err
    assert str(path) in error and field in error and expected in error, error
    assert "Traceback" not in error
    assert not out.exists(), "nothing started on a bad config"


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: PsmReachConfig(tool_yaw=float("nan")), "PsmReachConfig.tool_yaw"),
        (lambda: PsmReachConfig(tool_yaw=10.0), "PsmReachConfig.tool_yaw"),
        (lambda: EcmTrackConfig(start_ecm_q=(0.0, 0.0, 0.5, 0.0)), "EcmTrackConfig.start_ecm_q"),
        (lambda: EcmTrackConfig(start_ecm_q=(float("nan"), 0.0, 0.12, 0.0)), "EcmTrackConfig.start_ecm_q"),
        (lambda: EcmTrackConfig(park_psm_q=(9.0, 0.0, 0.1, 0.0, 0.0, 0.0)), "EcmTrackConfig.park_psm_q"),
        (lambda: EcmTrackConfig(distractor_count=100000), "EcmTrackConfig.distractor_count"),
        (lambda: EcmTrackConfig(distractor_count=-1), "EcmTrackConfig.distractor_count"),
    ],
)
def test_task_configs_refuse_bad_values_by_name(make, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        make().validate()


def test_task_config_values_from_yaml_are_checked_by_name(tmp_path):
    path = tmp_path / "task.yaml"
    path.write_text("tool_yaw: .nan\n")
    config = load_typed(PsmReachConfig, path)
    with pytest.raises(ValueError, match="tool_yaw.*nan"):
        config.validate()


class _Scripted:
    """An agent whose actions come from a list."""

    def __init__(self, actions):
        self.actions, self.seen = list(actions), []

    def reset(self, seed=None):
        pass

    def act(self, observation):
        self.seen.append(np.array(observation))
        return self.actions.pop(0)


@pytest.mark.parametrize(
    "observation, action, held, expected",
    [
        ([np.nan, 0.0, 0.0], [0.001, 0.0, 0.0], "held_nonfinite_observation", [0.0, 0.0, 0.0]),
        ([0.01, 0.0, 0.0], [np.inf, 0.0, 0.0], "held_bad_action", [0.0, 0.0, 0.0]),
        ([0.01, 0.0, 0.0], [1.0, -1.0, 0.001], "clipped_action", [0.004, -0.004, 0.001]),
    ],
)
def test_policy_system_holds_on_non_finite_numbers_and_clips_to_the_task_bounds(observation, action, held, expected):
    spec = task_spec("psm-reach", PsmReachConfig())
    agent = _Scripted([action])
    builder = DiagramBuilder()
    policy = builder.AddSystem(AgentPolicySystem(agent, spec))
    source = builder.AddSystem(ConstantVectorSource(np.asarray(observation, float)))
    builder.Connect(source.get_output_port(), policy.observation_port)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.05)  # one tick, at t = 0
    context = policy.GetMyContextFromRoot(simulator.get_context())
    np.testing.assert_allclose(policy.action_port.Eval(context), expected)
    counts = policy.counts(context)
    assert counts[held] == 1 and sum(counts.values()) == 1, counts
    assert (len(agent.seen) == 0) == (held == "held_nonfinite_observation"), "no act() on a NaN observation"


def test_real_config_defaults_validate_once_the_streamers_are_named():
    with pytest.raises(ValueError, match=r"scenario\.driver\.psm\.streamer_address: required"):
        RealConfig().validate()  # no default peer: a stranger must not become one
    config = RealConfig()
    config.scenario.driver.psm.streamer_address = "127.0.0.1:48061"
    config.scenario.driver.ecm.streamer_address = "127.0.0.1:48063"
    assert config.validate() is config
    assert dataclasses.asdict(config)["scenario"]["driver"]["stale_stop_after"] > 0
