"""ECM reach and ECM misorient: the goal box, the tip and roll controls, seeded resets, config errors, oracles."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import DiagramBuilder

from diagrams.compose import EcmTipIncrementIK, add_ecm_joint_increment_control, ecm_joints_for_tip
from diagrams.learners.oracles import run_oracle
from diagrams.tasks import default_config, make_task
from diagrams.tasks.ecm_misorient import EcmMisorientConfig, misorientation
from diagrams.tasks.ecm_reach import EcmReachConfig
from dvrk_drake import kinematics
from dvrk_drake.station import make_station


@pytest.fixture(scope="module")
def reach():
    return make_task("ecm-reach")


@pytest.fixture(scope="module")
def misorient():
    return make_task("ecm-misorient")


def no_interventions(task) -> bool:
    return sum(task.safety.intervention_counts(task.context).values()) == 0


def test_the_goal_box_is_surrols_relative_to_the_ecms_remote_centre(reach):
    # SurRoL's ECM base at (-0.05, 0, 1.0024) pitched 30 deg, its RCM link 0.6126 m ahead and 0.1016 m up,
    # turned -90 deg; its goal box x 0.45..0.55, y -0.05..0.05, z 0.60..0.70 (world).
    X_W_base = RigidTransform(RollPitchYaw(0.0, np.pi / 6, 0.0), [-0.05, 0.0, 1.0024])
    X_surrol_rcm = X_W_base @ RigidTransform(RollPitchYaw(0.0, 0.0, -np.pi / 2), [0.6126, 0.0, 0.1016])
    corners = np.array(list(itertools.product((0.45, 0.55), (-0.05, 0.05), (0.60, 0.70))))
    here = np.array([reach.X_rcm_W.inverse() @ (X_surrol_rcm.inverse() @ c) for c in corners])
    np.testing.assert_allclose(here.min(axis=0), reach.goal_low, atol=1e-3)  # still axis-aligned, to 1 mm
    np.testing.assert_allclose(here.max(axis=0), reach.goal_high, atol=1e-3)
    np.testing.assert_allclose(reach.start_tip_W, [0.446, 0.0, 0.832])  # the box's top centre
    np.testing.assert_allclose(reach.tip(), reach.X_rcm_W @ reach.start_tip_W, atol=1e-12)


def test_reach_steps_move_the_tip_by_the_action_within_the_speed_limits(reach):
    observation, info = reach.reset(np.random.default_rng(3))
    np.testing.assert_allclose(observation, reach.tip() - reach.goal(), atol=1e-12)
    np.testing.assert_allclose(info["goal"], reach.goal())
    rng = np.random.default_rng(4)
    for _ in range(20):
        tip = reach.tip()
        action = reach.spec.high * rng.choice([-1.0, 1.0], 3)  # full diagonal steps
        signals = reach.step(action)
        np.testing.assert_allclose(reach.tip() - tip, action, atol=1e-12)
        np.testing.assert_allclose(signals[:3], reach.tip() - reach.goal(), atol=1e-12)
        assert reach.reward(signals) == pytest.approx(-np.linalg.norm(signals[:3]))
    assert reach.ecm_position()[3] == 0.0 and no_interventions(reach)  # the roll held, nothing clipped


def test_reach_in_multibody_mode_tracks_the_steps():
    task = make_task("ecm-reach", replace(default_config("ecm-reach"), mode="multibody"))
    task.reset(np.random.default_rng(5))
    for k in range(6):
        tip = task.tip()
        action = task.spec.high * np.array([1.0, -1.0, 1.0]) * (1 if k % 2 == 0 else -1)
        task.step(action)
        np.testing.assert_allclose(task.tip() - tip, action, atol=0.02 * np.linalg.norm(action))
    assert no_interventions(task)


def test_the_tip_ik_holds_where_the_ecm_cannot_reach():
    builder = DiagramBuilder()
    ik = builder.AddSystem(EcmTipIncrementIK())
    builder.ExportInput(ik.GetInputPort("tip_increment"), "increment")
    builder.ExportInput(ik.GetInputPort("ecm_position_measured"), "measured")
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    q = np.array([0.3, -0.2, 0.1, 0.4])
    diagram.GetInputPort("measured").FixValue(context, q)
    for increment, expected_tip_step in (([0.002, -0.001, 0.003], [0.002, -0.001, 0.003]), ([0.0, 0.0, 0.5], None)):
        diagram.GetInputPort("increment").FixValue(context, increment)
        command = ik.GetOutputPort("ecm_position_command").Eval(ik.GetMyContextFromRoot(context))
        if expected_tip_step is None:  # above the RCM: held
            np.testing.assert_array_equal(command, q)
        else:
            moved = kinematics.ecm_forward(command)[:3, 3] - kinematics.ecm_forward(q)[:3, 3]
            np.testing.assert_allclose(moved, expected_tip_step, atol=1e-12)
            assert command[3] == q[3]
    with pytest.raises(ValueError, match="ecm_inverse"):
        ecm_joints_for_tip([0.0, 0.0, 0.1], q)


def test_misorientation_follows_the_roll_one_for_one_and_starts_look_at_the_table(misorient):
    task = misorient
    for seed in range(5):
        observation, info = task.reset(np.random.default_rng(seed))
        q = task.ecm_position()
        assert abs(observation[0]) >= task.config.min_start_misorientation
        x_min, x_max, y_min, y_max = task.table_limits
        assert x_min <= info["target"][0] <= x_max and y_min <= info["target"][1] <= y_max
        point, depth = task.viewed_point(q)
        np.testing.assert_allclose(point, info["target"], atol=1e-12)
        assert depth >= task.config.min_view_distance
        level = q.copy()
        level[3] -= observation[0]
        assert abs(task.task_system.misorientation_at(level)) < 1e-9  # the level roll is the start roll - angle
    before = task.misorientation()
    signals = task.step(np.array([0.03]))
    assert signals[0] == pytest.approx(before + 0.03, abs=1e-12)
    np.testing.assert_allclose(task.ecm_position()[:3], q[:3])  # only the roll moves
    assert task.reward(signals) == pytest.approx(-abs(signals[0])) and no_interventions(task)


def test_misorientation_is_the_roll_about_the_optical_axis():
    R_level = RollPitchYaw(np.pi, 0.0, 0.0).ToRotationMatrix().matrix()  # looking straight down
    assert misorientation(R_level, R_level) == 0.0
    for roll in (0.2, -1.0):
        rolled = R_level @ RollPitchYaw(0.0, 0.0, roll).ToRotationMatrix().matrix()
        assert misorientation(rolled, R_level) == pytest.approx(roll, abs=1e-12)


@pytest.mark.parametrize("fixture", ["reach", "misorient"])
def test_the_reset_is_seeded(fixture, request):
    task = request.getfixturevalue(fixture)
    draws = []
    for seed in (11, 11, 12):
        observation, info = task.reset(np.random.default_rng(seed))
        draws.append((observation, task.ecm_position(), info.get("goal", info.get("target"))))
    for first, again in zip(draws[0], draws[1]):
        np.testing.assert_array_equal(first, again)
    assert not np.allclose(draws[0][2], draws[2][2])


@pytest.mark.parametrize("name, seed", [("ecm-reach", 300), ("ecm-misorient", 400)])
def test_the_oracle_succeeds_on_seeded_episodes(name, seed):
    results = run_oracle(name, episodes=5, seed=seed)
    assert all(r.success for r in results) and max(r.steps for r in results) < default_config(name).max_episode_steps


@pytest.mark.parametrize(
    "config, message",
    [
        (EcmReachConfig(mode="rigid"), r"EcmReachConfig\.mode: expected one of"),
        (EcmReachConfig(step_bound=0.02), r"EcmReachConfig\.step_bound"),
        (EcmReachConfig(success_threshold=0.0), r"EcmReachConfig\.success_threshold"),
        (EcmReachConfig(tick_offset=0.05), r"EcmReachConfig\.tick_offset: expected a value in \(0, min"),
        (EcmReachConfig(goal_low=[0.4, 0.0]), r"EcmReachConfig\.goal_low: expected 3 finite numbers"),
        (EcmReachConfig(goal_high=[0.5, 0.05, float("nan")]), r"EcmReachConfig\.goal_high\[2\]"),
        (EcmReachConfig(goal_low=[0.5, -0.05, 0.732]), r"goal_low / goal_high: expected low < high"),
        (
            EcmReachConfig(goal_low=[0.1, -0.05, 0.732]),
            r"goal_low / goal_high: the box point .* out of the ECM's reach",
        ),
        (EcmReachConfig(goal_high=[0.496, 0.05, 0.93]), r"out of the ECM's reach"),  # above the RCM
        (EcmReachConfig(min_goal_distance=0.09), r"EcmReachConfig\.min_goal_distance: expected at most half"),
        (EcmReachConfig(park_psm_q=[0.0] * 5), r"EcmReachConfig\.park_psm_q: expected 6 joint values"),
        (EcmMisorientConfig(step_bound=0.1), r"EcmMisorientConfig\.step_bound"),
        (EcmMisorientConfig(success_threshold=0.5), r"EcmMisorientConfig\.success_threshold"),
        (EcmMisorientConfig(start_low=[-2.0, 0.0, 0.05, 0.0]), r"EcmMisorientConfig\.start_low: expected 4 joint"),
        (EcmMisorientConfig(start_high=[0.1, 0.1, 0.1]), r"EcmMisorientConfig\.start_high: expected 4 joint"),
        (EcmMisorientConfig(start_low=[1.0, 0.0, 0.05, 0.0]), r"start_low / start_high: expected low <= high"),
        (EcmMisorientConfig(start_low=[0.0, 0.0, 0.01, 0.0]), r"start_low: expected an insertion at or above"),
        (EcmMisorientConfig(min_start_misorientation=0.001), r"min_start_misorientation: expected at least"),
        (EcmMisorientConfig(max_episode_steps=0), r"EcmMisorientConfig\.max_episode_steps"),
    ],
)
def test_bad_configs_name_the_field_and_what_is_expected(config, message):
    with pytest.raises(ValueError, match=message):
        config.validate()


def test_a_start_range_the_task_cannot_use_is_named_at_reset():
    # Every start within 0.01 rad of level, none misoriented by 0.5 rad.
    config = EcmMisorientConfig(
        start_low=[0.0, 0.0, 0.12, -0.01], start_high=[0.0, 0.0, 0.12, 0.01], min_start_misorientation=0.5
    )
    task = make_task("ecm-misorient", config)
    with pytest.raises(
        RuntimeError, match=r"no start in 1000 draws .* widen EcmMisorientConfig\.start_low / start_high"
    ):
        task.reset(np.random.default_rng(0))


def test_joint_increment_control_names_bad_joints():
    station = make_station()
    builder = DiagramBuilder()
    builder.AddSystem(station)
    for joints in ((), (0, 0), (4,)):
        with pytest.raises(ValueError, match=r"joints: expected distinct ECM joint indices in \[0, 4\)"):
            add_ecm_joint_increment_control(builder, station, 0.01, joints=joints)


def test_the_methods_that_act_in_the_adl_space_skip_the_tasks_it_does_not_cover():
    from diagrams.learners.methods import METHODS, get_method
    from diagrams.tasks.registry import get_task

    for task in ("ecm-reach", "ecm-misorient"):
        runs = {name for name, method in METHODS.items() if method.runs_on(get_task(task))}
        assert {"sac-sb3", "mbpo"} <= runs
        assert not runs & {"sf-gpi", "greedy-z", "mbpo-adl", "combo-adl", "sf-gpi-nonhuman"}
    assert get_method("greedy-z").runs_on(get_task("ecm-static"))
    assert get_method("sf-gpi").runs_on(get_task("ecm-active"))
    assert "ADL space Z" in get_method("sf-gpi").scope()
