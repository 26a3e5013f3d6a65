"""The ADL obstacle channel without Drake: the via-point minimum-jerk model, the built-in reach-over
activities and their object, the channel on trials, augmentation and the non-human control's copy of it,
the obstacle Z (f on the robot and the human side), obstacle transitions, and greedy-z's goal part."""

import numpy as np
import pytest

from sf_policy.adl import (
    BUILTIN_ACTIVITIES,
    OBSTACLE_ACTIVITIES,
    OBSTACLE_SETS,
    Representation,
    Trial,
    adl_set,
    augment,
    builtin_dataset,
    load_adl,
    make_transitions,
    nonhuman_dataset,
)
from sf_policy.adl.motor_models import _via_coefficients, _via_jerk_cost, minimum_jerk_profile, minimum_jerk_via
from sf_policy.adl.rewards import ACTIVITY_REWARDS, OBSTACLE_REWARDS, segment_distance, task_families, trial_rewards
from sf_policy.adl.transitions import object_in_goal_frame
from sf_policy.agents import GreedyZAgent
from sf_policy.task_spec import TaskSpec

STATE_SCALE = 0.07
WALL_HEIGHT = 0.045


def obstacle_spec(**obstacle_changes) -> TaskSpec:
    """A reach-around-like spec: tip − goal (3), context (tip − wall top 3, the wall's half width 2)."""
    obstacle = {"top_index": 3, "base_offset": (0.0, 0.0, -WALL_HEIGHT)}
    obstacle.update(obstacle_changes)
    return TaskSpec(
        name="psm-obstacle-test",
        embodiment="psm",
        observation_dim=8,
        action_dim=3,
        history=1,
        action_low=(-0.004,) * 3,
        action_high=(0.004,) * 3,
        observation_offset=(0.0,) * 8,
        state_scale=STATE_SCALE,
        max_episode_steps=300,
        success_threshold=0.003,
        extras={"context_dim": 5, "obstacle": obstacle},
    )


@pytest.fixture(scope="module")
def over_object():
    return builtin_dataset(seed=0, trials_per_activity=6, activities=adl_set("over-object"))


@pytest.fixture(scope="module")
def fitted(over_object):
    return Representation().fit(over_object.all_trials(), obstacle_spec())


def test_the_via_point_model_passes_the_via_point_from_rest_to_rest_with_the_least_jerk():
    start, via, end = np.zeros(3), np.array([0.5, 0.0, 0.3]), np.array([1.0, 0.0, 0.0])
    path = minimum_jerk_via(start, via, end, 2001)
    np.testing.assert_allclose(path[0], start, atol=1e-12)
    np.testing.assert_allclose(path[-1], end, atol=1e-12)
    assert np.linalg.norm(path - via, axis=1).min() < 1e-3  # passed (to the sampling)
    velocity = np.diff(path, axis=0) * 2000
    assert np.abs(velocity[[0, -1]]).max() < 1e-4  # at rest at both ends
    assert np.abs(np.diff(velocity, axis=0)).max() * 2000 < 50  # no jump in velocity at the via point
    # The chosen via time is the least-jerk one: any other costs more.
    costs = {t: _via_jerk_cost(_via_coefficients(start, via, end, t), t) for t in (0.3, 0.5, 0.7)}
    assert costs[0.5] < min(costs[0.3], costs[0.7])
    # A via point on the straight line at its minimum-jerk position gives the straight minimum-jerk reach.
    straight = minimum_jerk_via(start, np.array([0.5, 0.0, 0.0]), end, 101)
    np.testing.assert_allclose(straight[:, 0], minimum_jerk_profile(np.linspace(0.0, 1.0, 101)), atol=1e-9)


def test_the_reach_over_activities_pass_above_their_object_and_end_beyond_and_below_its_top(over_object):
    assert tuple(OBSTACLE_SETS["over-object"]) == OBSTACLE_ACTIVITIES
    assert not set(OBSTACLE_ACTIVITIES) & set(BUILTIN_ACTIVITIES)  # 'builtin' and the ablations' draws unchanged
    assert load_adl("builtin", trials_per_activity=1).activities() == list(BUILTIN_ACTIVITIES)
    for trial in over_object.all_trials():
        assert trial.has_obstacle and not trial.has_grasp
        base, top = trial.obstacle
        assert top[2] > base[2] and np.allclose(top[:2], base[:2])  # an upright object
        forward = (top[:2] - trial.position[0, :2]) / np.linalg.norm(top[:2] - trial.position[0, :2])
        along = (trial.position[:, :2] - top[:2]) @ forward
        over = np.abs(along) < 0.01  # within 1 cm of the object's top centre, along the reach
        assert over.any() and (trial.position[over, 2] > top[2] + 0.01).all(), trial.source
        assert along[-1] > 0.01 and trial.position[-1, 2] < top[2], trial.source  # beyond it and below its top
    other = builtin_dataset(seed=0, trials_per_activity=1, activities=["spoon-pick"])
    assert not other.all_trials()[0].has_obstacle
    # A subset gives the same trials as a larger set (each activity has its own generator).
    single = builtin_dataset(seed=0, trials_per_activity=6, activities=["reach-over-mug"])
    np.testing.assert_array_equal(
        single.trials("reach-over-mug")[3].position, over_object.trials("reach-over-mug")[3].position
    )


def test_a_trial_refuses_a_malformed_obstacle_naming_it():
    time, position = np.arange(3) * 0.1, np.zeros((3, 3))
    with pytest.raises(ValueError, match=r"Trial.obstacle \(here\): expected finite \(2, 3\)"):
        Trial(time, position, None, None, None, "a", "here", obstacle=np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"Trial.obstacle \(here\): the top centre equals the base centre"):
        Trial(time, position, None, None, None, "a", "here", obstacle=np.ones((2, 3)))


def test_augmentation_moves_the_object_with_the_trial_and_the_control_copies_it(over_object):
    trials = over_object.trials("reach-into-box")[:3]
    copies = augment(trials, np.random.default_rng(1), copies=2)
    for copy in copies[len(trials) :]:
        original = trials[[t.source for t in trials].index(copy.source.split("#")[0])]
        for row in range(2):  # distances from every sample to the object's points are kept
            np.testing.assert_allclose(
                np.linalg.norm(copy.position - copy.obstacle[row], axis=1),
                np.linalg.norm(original.position - original.obstacle[row], axis=1),
                atol=1e-9,
            )
    control = nonhuman_dataset(over_object, seed=0)
    for trial in control.all_trials():
        human = next(t for t in over_object.all_trials() if t.source in trial.source)
        np.testing.assert_array_equal(trial.obstacle, human.obstacle)


def test_obstacle_z_holds_the_goal_the_top_and_the_base_on_both_sides(fitted, over_object):
    assert fitted.state_dim == 9 and fitted.action_dim == 3
    tip_goal, tip_top, half_width = np.array([0.01, -0.02, 0.03]), np.array([-0.005, 0.0, 0.012]), [0.02, 0.0]
    z = fitted.state_to_z(np.concatenate([tip_goal, tip_top, half_width]))
    np.testing.assert_allclose(z[:3], tip_goal / STATE_SCALE)
    np.testing.assert_allclose(z[3:6], tip_top / STATE_SCALE)
    np.testing.assert_allclose(z[6:], (tip_top + [0.0, 0.0, WALL_HEIGHT]) / STATE_SCALE)  # the base is below
    np.testing.assert_allclose(fitted.newest_goal_offset(z), tip_goal / STATE_SCALE)
    trial = over_object.trials("reach-into-pot")[0]
    frames = fitted.human_frames(trial)
    base, top = trial.obstacle
    scale = fitted.human_scale
    end_to_top = frames[:, 3:6] - frames[:, :3]  # (end − top) / scale on every row, end the resampled last point
    np.testing.assert_allclose(end_to_top, np.tile(end_to_top[0], (len(frames), 1)), atol=1e-12)
    np.testing.assert_allclose(end_to_top[0], (trial.position[-1] - top) / scale, atol=2e-3)
    np.testing.assert_allclose(frames[:, 6:] - frames[:, 3:6], np.tile((top - base) / scale, (len(frames), 1)))
    np.testing.assert_allclose(frames[-1, :3], 0.0, atol=1e-9)  # relative to the end point
    plain = builtin_dataset(seed=0, trials_per_activity=1, activities=["spoon-pick"]).all_trials()
    with pytest.raises(ValueError, match="no-go volume.*spoon-pick.*'over-object'"):
        Representation().fit(plain, obstacle_spec())


def test_obstacle_transitions_move_all_three_parts_by_the_action_and_reward_the_goal_part(fitted, over_object):
    trials = over_object.trials("reach-over-mug")[:2]
    transitions = make_transitions(trials, obstacle_spec(), fitted, np.random.default_rng(0), counterfactual_copies=1)
    assert transitions.state.shape[1] == 9 and transitions.action.shape[1] == 3
    assert transitions.reward.shape[1] == len(ACTIVITY_REWARDS)
    np.testing.assert_allclose(
        transitions.next_state - transitions.state, np.tile(transitions.action, 3), atol=1e-5
    )  # demonstrated and replayed alike
    frames = fitted.human_frames(trials[0])
    count = len(frames) - 1
    demonstrated = trial_rewards(frames[:, :3], frames[1:, :3], np.diff(frames[:, :3], axis=0), ACTIVITY_REWARDS)
    np.testing.assert_allclose(transitions.reward[:count], demonstrated, atol=1e-5)


def test_a_malformed_obstacle_spec_is_refused_naming_the_field():
    with pytest.raises(ValueError, match=r"extras\['obstacle'\]\['top_index'\]"):
        obstacle_spec(top_index=6)  # three components from 6 pass the observation's end
    with pytest.raises(ValueError, match=r"extras\['obstacle'\]\['base_offset'\]"):
        obstacle_spec(base_offset=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"extras\['obstacle'\]: expected a dict"):
        obstacle_spec(height=1.0)


def test_greedy_z_steps_at_the_goal_part_only(fitted):
    spec = obstacle_spec()
    agent = GreedyZAgent(fitted, spec, seed=0)
    observation = np.concatenate([[0.03, 0.0, 0.0], [0.0, 0.0, -0.03], [0.02, 0.0]])  # goal straight behind -x
    action = agent.act(observation)
    assert action[0] < -0.003  # towards the goal, whatever the wall


def test_clearance_penalises_coming_closer_to_the_object_than_the_demonstration_did(fitted, over_object):
    points = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 2.0], [1.0, 0.0, -1.0], [0.3, 0.4, 1.0]])
    np.testing.assert_allclose(
        segment_distance(points, np.zeros(3), np.array([0.0, 0.0, 1.0])), [0.0, 1.0, np.sqrt(2), 0.5]
    )
    assert task_families(ACTIVITY_REWARDS, grasp=False, obstacle=True) == ACTIVITY_REWARDS + OBSTACLE_REWARDS
    families = ACTIVITY_REWARDS + OBSTACLE_REWARDS
    trial = over_object.trials("reach-into-box")[0]
    frames = fitted.human_frames(trial)
    base, top = object_in_goal_frame(frames)
    kept = segment_distance(frames[:, :3], base, top).min()
    assert kept > 0.0
    rewards = trial_rewards(
        frames[:, :3], frames[1:, :3], np.diff(frames[:, :3], axis=0), families, obstacle=(base, top)
    )
    np.testing.assert_array_equal(rewards[:, 3], 0.0)  # the demonstration never comes closer than it kept
    on_the_object = np.stack([base + 0.5 * (top - base)])
    penalty = trial_rewards(frames[:, :3], on_the_object, np.zeros((1, 3)), families, obstacle=(base, top))[0, 3]
    assert penalty == pytest.approx(-kept)
    # In metres: the object's points in the end-relative frame are (point - end) / human_scale.
    end = trial.position[-1]
    np.testing.assert_allclose(top * fitted.human_scale, trial.obstacle[1] - end, atol=2e-3)
    with pytest.raises(ValueError, match="clearance.*no obstacle channel"):
        from sf_policy.adl.representation import Representation
        from sf_policy.task_spec import TaskSpec

        plain = TaskSpec("p", "psm", 3, 3, 1, (-0.004,) * 3, (0.004,) * 3, (0.0,) * 3, STATE_SCALE, 10, 0.003)
        spoon = builtin_dataset(seed=0, trials_per_activity=1, activities=["spoon-pick"]).all_trials()
        make_transitions(
            spoon, plain, Representation().fit(spoon, plain), np.random.default_rng(0), reward_families=families
        )
