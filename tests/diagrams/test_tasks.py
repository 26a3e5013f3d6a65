"""Task Diagrams on the real station: specs, reset distributions, action effects, vision agreement."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from diagrams.tasks import EcmTrackConfig, PsmReachConfig, default_config, make_task, task_spec
from diagrams.tasks.trajectory import closed_path, view_workspace
from dvrk_drake.camera import CameraConfig
from dvrk_drake.timing import ControlTiming
from sf_policy.task_spec import TaskSpec


@pytest.fixture(scope="module")
def psm_task():
    return make_task("psm-reach")


@pytest.fixture(scope="module")
def ecm_static():
    return make_task("ecm-static")


@pytest.fixture(scope="module")
def ecm_active():
    return make_task("ecm-active")


def test_task_specs_follow_the_paper():
    psm, static, active = (task_spec(n) for n in ("psm-reach", "ecm-static", "ecm-active"))
    assert all(isinstance(s, TaskSpec) for s in (psm, static, active))
    assert (psm.observation_dim, psm.action_dim, psm.history, psm.score) == (3, 3, 1, "success")
    assert (static.observation_dim, static.action_dim, static.history, static.score) == (6, 2, 3, "success")
    assert (active.max_episode_steps, active.success_threshold, active.score) == (800, 25.0, "fraction")
    assert (psm.max_episode_steps, psm.success_threshold) == (300, 0.005)
    assert (static.max_episode_steps, static.success_threshold) == (150, 10.0)
    np.testing.assert_allclose(static.offset, [319.5, 239.5] * 3)
    np.testing.assert_allclose(static.high, [0.025, 0.025])
    assert (
        psm.high[0] * np.sqrt(3) / psm.control_period <= 0.1 + 1e-12
    )  # a diagonal step inside the filter's 0.1 m/s cap
    J = static.image_jacobian_matrix()
    assert J[0, 0] > 100 and J[1, 1] > 100 and abs(J[0, 1]) < 1e-3 * J[0, 0]  # +yaw -> +u, +pitch -> +v
    with pytest.raises(ValueError, match="task name"):
        task_spec("psm-grasp")
    with pytest.raises(ValueError, match="EcmTrackConfig"):
        task_spec("ecm-static", PsmReachConfig())
    with pytest.raises(ValueError, match="mode"):
        task_spec("psm-reach", PsmReachConfig(mode="rigid"))
    small = task_spec("ecm-static", EcmTrackConfig(camera=CameraConfig(width=320, height=240), history=1))
    assert small.observation_dim == 2 and small.offset.tolist() == [159.5, 119.5]


def test_closed_path_is_a_smooth_loop_inside_its_box_and_reproducible():
    box = (0.5, 0.7, -0.05, 0.05)
    path = closed_path(np.random.default_rng(3), box, 2000)
    again = closed_path(np.random.default_rng(3), box, 2000)
    np.testing.assert_array_equal(path, again)
    assert path.shape == (2000, 2)
    assert np.all(path[:, 0] >= box[0] - 1e-12) and np.all(path[:, 0] <= box[1] + 1e-12)
    assert np.all(path[:, 1] >= box[2] - 1e-12) and np.all(path[:, 1] <= box[3] + 1e-12)
    segments = np.linalg.norm(np.diff(np.vstack([path, path[:1]]), axis=0), axis=1)
    assert segments.max() / segments.mean() < 2.0  # closes on itself at about constant speed
    with pytest.raises(ValueError, match="box"):
        closed_path(np.random.default_rng(0), (1.0, 0.0, 0.0, 1.0))


def test_view_workspace_lies_in_the_central_image(ecm_static):
    task = ecm_static
    box = view_workspace(task.camera, task.X_W_camera_start, task.plane_z, 0.5)
    corners = np.array([[x, y, task.plane_z] for x in box[:2] for y in box[2:]])
    uv = task.camera.project(corners, task.X_W_camera_start)
    w, h = task.camera.width - 1, task.camera.height - 1
    assert np.all(uv[:, 0] >= 0.25 * w - 1e-6) and np.all(uv[:, 0] <= 0.75 * w + 1e-6)
    assert np.all(uv[:, 1] >= 0.25 * h - 1e-6) and np.all(uv[:, 1] <= 0.75 * h + 1e-6)


def test_psm_reset_places_goal_above_gauze_and_actions_move_the_tip_exactly(psm_task):
    task = psm_task
    for seed in range(3):
        observation, info = task.reset(np.random.default_rng(seed))
        goal = info["goal"]
        np.testing.assert_allclose(observation, task.jaw_tip() - goal, atol=1e-9)
        assert np.all(goal[:2] >= task.gauze_low) and np.all(goal[:2] <= task.gauze_high)
        np.testing.assert_allclose(goal[2], task.gauze_z + task.config.goal_height)
        assert 0.03 < info["distance"] < 0.15
    before = task.jaw_tip()
    action = np.array([0.002, -0.0015, -0.0025])
    signals = task.step(action)
    # Kinematic mode: the step's effect shows at its end (no step of delay), the jaw orientation held.
    np.testing.assert_allclose(task.jaw_tip() - before, action, atol=2e-5)
    np.testing.assert_allclose(signals[:3], task.jaw_tip() - task.goal(), atol=1e-9)
    assert task.reward(signals) == pytest.approx(-np.linalg.norm(signals[:3]))
    assert sum(task.safety.intervention_counts(task.context).values()) == 0


def test_psm_ik_filter_and_station_run_in_order_once_per_step(psm_task):
    """A full diagonal step: the IK takes it just after the step's start, the filter passes it unclipped
    right after, the station samples it mid-period, so it shows in the measured tip at the end of the same
    step, at every step (also where float rounding puts the step boundary a hair before k * P)."""
    task = psm_task
    c = task.config
    period = c.control_period
    assert (task.ik.config.control_period, task.ik.config.tick_offset) == (period, c.ik_tick_offset)
    assert (task.safety.config.control_period, task.safety.config.tick_offset) == (period, c.filter_tick_offset)
    assert 0.0 < c.ik_tick_offset < c.filter_tick_offset < 0.5 * period
    # The one staleness limit, the hardware station's too (simulated measurements are never that old).
    assert task.safety.config.measurement_timeout == c.measurement_timeout == ControlTiming.measurement_timeout
    assert task.station.scenario.timing.measurement_timeout == c.measurement_timeout
    task.reset(np.random.default_rng(21))
    ik_context = task.ik.GetMyContextFromRoot(task.context)
    safety_context = task.safety.GetMyContextFromRoot(task.context)
    station_context = task.station.GetMyContextFromRoot(task.context)

    def ik_command():
        return np.array(task.ik.GetOutputPort("psm_position_command").Eval(ik_context))

    def safe():
        return np.array(task.safety.GetOutputPort("position_safe").Eval(safety_context))

    def measured():
        return np.array(task.station.GetOutputPort("psm_position_measured").Eval(station_context))

    signs = np.array([[1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [1.0, 1.0, 1.0], [-1.0, -1.0, 1.0]])
    for k in range(24):  # through times where the summed step boundaries drift below k * P
        action = task.spec.high * signs[k % 4]  # 4 mm per axis, 6.9 mm diagonally
        tip, q = task.jaw_tip(), measured()
        if k % 6 == 5:  # now and then, look inside the step
            t0 = task.context.get_time()
            task.diagram.GetInputPort("action").FixValue(task.context, action)
            task.simulator.AdvanceTo(t0 + 0.5 * c.ik_tick_offset)  # nothing has ticked yet
            np.testing.assert_array_equal(ik_command(), q)
            task.simulator.AdvanceTo(0.5 * (c.ik_tick_offset + c.filter_tick_offset) + t0)  # the IK has
            assert np.abs(ik_command() - q).max() > 1e-3
            np.testing.assert_array_equal(safe(), q)
            task.simulator.AdvanceTo(t0 + 2.0 * c.filter_tick_offset)  # the filter took it, unclipped
            np.testing.assert_array_equal(safe(), ik_command())
            np.testing.assert_array_equal(measured(), q)
            task.simulator.AdvanceTo(t0 + 0.75 * period)  # the station sampled it
            np.testing.assert_array_equal(measured(), safe())
            task.simulator.AdvanceTo(t0 + period)
        else:
            task.step(action)
        np.testing.assert_allclose(task.jaw_tip() - tip, action, atol=1e-6)
    assert sum(task.safety.intervention_counts(task.context).values()) == 0


def test_ecm_action_and_target_motion_show_at_the_end_of_the_same_step_every_step(ecm_active):
    task = ecm_active
    observation, _ = task.reset(np.random.default_rng(3))
    rng = np.random.default_rng(4)
    for _ in range(40):  # through times where the summed step boundaries drift below k * P
        q, index = task.ecm_position(), task.task_system.path_index(task.context)
        action = rng.uniform(task.spec.low, task.spec.high)
        signals = task.step(action)
        np.testing.assert_allclose(task.ecm_position() - q, [*action, 0.0, 0.0], atol=1e-12)
        assert task.task_system.path_index(task.context) == (index + task.task_system.points_per_step) % 2000
        np.testing.assert_array_equal(signals[:4], observation[2:])  # one frame shift per step
        np.testing.assert_allclose(signals[4:6], task.centroid_for(task.ecm_position(), task.target_pose())[:2])
        observation = signals[:6]


@pytest.mark.parametrize("mode, tolerance", [("kinematic", 1e-6), ("multibody", 0.01)])
def test_psm_step_shows_at_the_end_of_the_same_step_and_the_measurement_is_fresh_at_the_filter(mode, tolerance):
    base = default_config("psm-reach")
    # At the filter's tick the measurement is current (kinematic) or from the plant step 1 ms before
    # (multibody), so even a 2 ms staleness limit never trips.
    config = replace(base, mode=mode, measurement_timeout=2.0 * base.filter_tick_offset)
    task = make_task("psm-reach", config)
    task.reset(np.random.default_rng(4))
    for k in range(8):
        action = task.spec.high * np.array([1.0, -1.0, -1.0]) * (1 if k % 2 == 0 else -1)
        tip = task.jaw_tip()
        task.step(action)
        # Multibody: the PD tracks within 1 % of the step (0.07 mm) by the end of the step that commanded it.
        np.testing.assert_allclose(task.jaw_tip() - tip, action, atol=tolerance * np.linalg.norm(action))
    assert sum(task.safety.intervention_counts(task.context).values()) == 0  # stale_measurement included


def test_psm_state_scale_matches_start_distances(psm_task):
    distances = [psm_task.reset(np.random.default_rng(100 + k))[1]["distance"] for k in range(40)]
    assert 0.5 < np.mean(distances) / psm_task.spec.state_scale < 2.0


def test_ecm_actions_increment_yaw_and_pitch_and_image_jacobian_predicts_motion(ecm_static):
    task = ecm_static
    observation, info = task.reset(np.random.default_rng(5))
    assert info["in_view"] and observation.shape == (6,)
    np.testing.assert_allclose(observation[:2], observation[4:])  # history starts filled
    q0 = task.ecm_position()
    action = np.array([0.004, -0.003])
    signals = task.step(action)
    np.testing.assert_allclose(task.ecm_position() - q0, [0.004, -0.003, 0.0, 0.0], atol=1e-12)
    predicted = observation[4:] + task.spec.image_jacobian_matrix() @ action
    assert np.linalg.norm(signals[4:6] - predicted) < 0.2 * np.linalg.norm(signals[4:6] - observation[4:])
    np.testing.assert_allclose(signals[:4], observation[2:])  # frames shift, oldest first
    distances = [task.reset(np.random.default_rng(200 + k))[1]["distance"] for k in range(40)]
    assert 0.5 < np.mean(distances) / task.spec.state_scale < 2.0


def test_moving_cube_advances_two_path_points_per_step_and_stays_on_its_loop(ecm_active):
    task = ecm_active
    task.reset(np.random.default_rng(1))
    path = task.task_system.path(task.context)
    assert path.shape == (2000, 3) and np.ptp(path[:, 2]) == 0.0
    index = task.task_system.path_index(task.context)
    start = task.target_pose()[:3]
    np.testing.assert_allclose(start, path[index])
    upcoming = task.upcoming_target_position()
    task.step(np.zeros(2))
    np.testing.assert_allclose(task.target_pose()[:3], upcoming)
    np.testing.assert_allclose(task.target_pose()[:3], path[(index + 2) % 2000])
    for _ in range(9):
        task.step(np.zeros(2))
    assert task.task_system.path_index(task.context) == (index + 20) % 2000
    # Every point of the loop starts in view from the start pose.
    uv = task.camera.project(path, task.X_W_camera_start)
    assert np.all(uv >= 0) and np.all(uv[:, 0] <= task.camera.width - 1) and np.all(uv[:, 1] <= task.camera.height - 1)


def test_reset_restores_the_snapshot_reproducibly(ecm_active):
    task = ecm_active
    first, _ = task.reset(np.random.default_rng(9))
    trace = [task.step(np.array([0.01, -0.02]))[:6] for _ in range(5)]
    again, _ = task.reset(np.random.default_rng(9))
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(trace, [task.step(np.array([0.01, -0.02]))[:6] for _ in range(5)])
    assert task.context.get_time() == pytest.approx(0.5)


def test_rendered_and_analytic_centroids_agree_in_the_ecm_scene():
    config = replace(default_config("ecm-static"), vision="rendered", camera=CameraConfig(width=320, height=240))
    task = make_task("ecm-static", config)
    context = task.context
    errors = []
    for seed in range(12):
        rendered, info = task.reset(np.random.default_rng(seed))
        analytic = task.analytic_vision.GetOutputPort("centroid").Eval(
            task.analytic_vision.GetMyContextFromRoot(context)
        )
        assert info["in_view"] and analytic[2] == 1.0
        errors.append(np.linalg.norm(rendered[4:6] - analytic[:2]))
        signals = task.step(np.array([0.01, 0.005]))  # one step too: the held sample is the step's image
        analytic = task.analytic_vision.GetOutputPort("centroid").Eval(
            task.analytic_vision.GetMyContextFromRoot(context)
        )
        errors.append(np.linalg.norm(signals[4:6] - analytic[:2]))
    assert max(errors) < 1.0, errors


def test_psm_reach_in_multibody_mode_follows_the_commands():
    task = make_task("psm-reach", replace(default_config("psm-reach"), mode="multibody"))
    observation, info = task.reset(np.random.default_rng(0))
    for _ in range(60):
        signals = task.step(np.clip(-observation, task.spec.low, task.spec.high))
        observation = signals[:3]
        if task.info_from(signals)["success"]:
            break
    assert task.info_from(signals)["success"]


def test_make_task_rejects_mismatched_configs():
    with pytest.raises(ValueError, match="PsmReachConfig"):
        make_task("psm-reach", EcmTrackConfig())
    with pytest.raises(ValueError, match="moving"):
        make_task("ecm-active", EcmTrackConfig(moving=False))
    with pytest.raises(ValueError, match="vision"):
        make_task("ecm-static", EcmTrackConfig(vision="stereo"))
    for bad in (dict(ik_tick_offset=0.0), dict(ik_tick_offset=0.003), dict(filter_tick_offset=0.05)):
        with pytest.raises(ValueError, match="tick_offset"):
            replace(PsmReachConfig(), **bad).validate()  # ticks: 0 < IK < filter < min(plant step, P/2)
    for bad in (0.0, 0.05):
        with pytest.raises(ValueError, match="EcmTrackConfig.tick_offset"):
            EcmTrackConfig(tick_offset=bad).validate()
    with pytest.raises(ValueError, match="measurement_timeout"):
        PsmReachConfig(measurement_timeout=0.0).validate()
