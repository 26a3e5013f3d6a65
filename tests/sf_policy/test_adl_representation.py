"""f and g (the shared space Z) and the (s, a, r, s', a', done) transitions built from human trials."""

import json

import numpy as np
import pytest

from sf_policy.adl import (
    KNOWN_REWARD,
    Representation,
    Transitions,
    Trial,
    builtin_dataset,
    make_transitions,
    robot_step_bound_z,
)
from sf_policy.task_spec import ILLUSTRATIVE_SPECS, TaskSpec

PSM = ILLUSTRATIVE_SPECS["psm"]
ECM = ILLUSTRATIVE_SPECS["ecm"]

ECM_SKEWED = TaskSpec(
    name="ecm-active",
    embodiment="ecm",
    observation_dim=6,
    action_dim=2,
    history=3,
    action_low=(-0.02, -0.03),
    action_high=(0.02, 0.03),
    observation_offset=(320.0, 240.0) * 3,
    state_scale=60.0,
    image_jacobian=(-200.0, 35.0, -20.0, 240.0),
    max_episode_steps=150,
    success_threshold=10.0,
)


@pytest.fixture(scope="module")
def trials():
    dataset = builtin_dataset(seed=3, trials_per_activity=6)
    return dataset.all_trials()


@pytest.fixture(scope="module")
def fitted(trials):
    return {spec.name: Representation().fit(trials, spec) for spec in (PSM, ECM, ECM_SKEWED)}


def test_robot_state_to_z_subtracts_offset_and_scales(fitted):
    psm, ecm = fitted["psm-reach"], fitted["ecm-static"]
    np.testing.assert_allclose(psm.state_to_z([0.03, -0.015, 0.0]), [1.0, -0.5, 0.0])
    obs = np.array([[187.5, 127.5, 127.5, 67.5, 127.5, 127.5]])
    np.testing.assert_allclose(ecm.state_to_z(obs), [[1.0, 0.0, 0.0, -1.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="observation"):
        psm.state_to_z(np.zeros(6))


def test_psm_g_inverts_f_and_clips_to_the_step_bound(fitted):
    psm = fitted["psm-reach"]
    rng = np.random.default_rng(0)
    action = rng.uniform(-0.004, 0.004, size=(50, 3))
    np.testing.assert_allclose(psm.z_to_action(psm.action_to_z(action)), action, atol=1e-12)
    np.testing.assert_allclose(psm.action_to_z(action), action / 0.03)
    np.testing.assert_allclose(psm.z_to_action([10.0, -10.0, 0.05]), [0.004, -0.004, 0.0015])


@pytest.mark.parametrize("name", ["ecm-static", "ecm-active"])
def test_ecm_g_solves_the_image_jacobian_exactly(fitted, name):
    rep = fitted[name]
    spec = rep.task_spec
    jacobian = spec.image_jacobian_matrix()
    rng = np.random.default_rng(1)
    dq = rng.uniform(spec.low, spec.high, size=(40, 2))
    z = rep.action_to_z(dq)
    # sign convention: a Z action is the target's pixel motion J·Δq, in state units
    np.testing.assert_allclose(z, dq @ jacobian.T / spec.state_scale)
    np.testing.assert_allclose(rep.z_to_action(z), dq, atol=1e-12)
    clipped = rep.z_to_action(np.array([[100.0, -100.0]]))
    assert np.all(clipped <= spec.high + 1e-15) and np.all(clipped >= spec.low - 1e-15)
    assert np.any(np.isclose(np.abs(clipped), spec.high))


def test_step_bound_in_z():
    assert robot_step_bound_z(PSM) == pytest.approx(0.004 / 0.03)
    assert robot_step_bound_z(ECM) == pytest.approx(220 * 0.025 / 60)
    singular = TaskSpec(**{**ECM.__dict__, "image_jacobian": (1.0, 2.0, 2.0, 4.0)})
    with pytest.raises(ValueError, match="singular"):
        robot_step_bound_z(singular)


@pytest.mark.parametrize("name", ["psm-reach", "ecm-static"])
def test_fit_makes_typical_start_one_and_median_step_half_the_bound(fitted, trials, name):
    rep = fitted[name]
    starts = [np.linalg.norm(rep.human_frames(t)[0]) for t in trials]
    assert np.median(starts) == pytest.approx(1.0, rel=0.05)
    steps = np.concatenate([np.linalg.norm(np.diff(rep.human_frames(t), axis=0), axis=1) for t in trials])
    assert np.median(steps) == pytest.approx(rep.step_bound_z / 2, rel=0.05)
    report = rep.to_dict()["fit"]
    assert report["median_step_z"] == pytest.approx(rep.step_bound_z / 2, rel=0.05)


def test_to_dict_round_trip_is_plain_and_equal(fitted, trials):
    for rep in fitted.values():
        data = json.loads(json.dumps(rep.to_dict()))
        again = Representation.from_dict(data)
        assert again.human_scale == rep.human_scale and again.human_period_s == rep.human_period_s
        np.testing.assert_array_equal(again.human_frames(trials[0]), rep.human_frames(trials[0]))
        z = np.full((1, rep.action_dim), 0.1)
        np.testing.assert_array_equal(again.z_to_action(z), rep.z_to_action(z))
    with pytest.raises(ValueError, match="kind"):
        Representation.from_dict({"human_scale_m": 1.0})


def test_unfitted_representation_is_refused(trials):
    with pytest.raises(ValueError, match="not fitted"):
        Representation().state_to_z(np.zeros(3))
    with pytest.raises(ValueError, match="not fitted"):
        make_transitions(trials, PSM, Representation(), np.random.default_rng(0))


def _check_transition_structure(tr: Transitions, frame_dim: int):
    latest = slice(-frame_dim, None)
    np.testing.assert_allclose(tr.next_state[:, latest] - tr.state[:, latest], tr.action, atol=1e-5)
    # The activity's own rewards (contact, path, speed): a demonstrated step stays on the demonstrated path at
    # the demonstrated speed, and every trial passes its contact point once.
    contact, path, speed = tr.reward.T
    np.testing.assert_allclose(path, 0.0, atol=1e-5)
    np.testing.assert_allclose(speed, 0.0, atol=1e-5)
    assert np.all(contact <= 0.0)
    assert np.sum(np.abs(contact) < 1e-6) >= int(tr.done.sum())
    ends = tr.done == 1.0
    # every trial ends at its goal, and the demonstrated next action is the next row's action
    np.testing.assert_allclose(tr.next_state[ends][:, latest], 0.0, atol=1e-5)
    inner = np.flatnonzero(~ends)
    np.testing.assert_allclose(tr.next_action[inner], tr.action[inner + 1], atol=1e-6)
    np.testing.assert_array_equal(tr.next_action[ends], 0.0)
    for f in ("state", "action", "reward", "next_state", "next_action", "done"):
        assert getattr(tr, f).dtype == np.float32


def test_psm_transitions(fitted, trials):
    rep = fitted["psm-reach"]
    tr = make_transitions(trials, PSM, rep, np.random.default_rng(0), counterfactual_copies=0)
    assert tr.state.shape[1] == 3 and tr.action.shape[1] == 3 and len(tr) == tr.reward.shape[0]
    assert int(tr.done.sum()) == len(trials)
    _check_transition_structure(tr, 3)
    augmented = make_transitions(trials, PSM, rep, np.random.default_rng(0), augment_copies=2, counterfactual_copies=0)
    assert int(augmented.done.sum()) == 3 * len(trials)
    # rotating a trial keeps distances to the goal, so rewards are the same multiset
    np.testing.assert_allclose(
        np.sort(augmented.reward[len(tr) : 2 * len(tr)], axis=0), np.sort(tr.reward, axis=0), atol=1e-5
    )
    assert not np.allclose(augmented.state[len(tr) : 2 * len(tr)], tr.state)
    again = make_transitions(trials, PSM, rep, np.random.default_rng(0), augment_copies=2, counterfactual_copies=0)
    np.testing.assert_array_equal(again.state, augmented.state)


def test_ecm_transitions_stack_three_frames(fitted, trials):
    rep = fitted["ecm-static"]
    tr = make_transitions(trials, ECM, rep, np.random.default_rng(0), augment_copies=1, counterfactual_copies=0)
    assert tr.state.shape[1] == 6 and tr.action.shape[1] == 2
    _check_transition_structure(tr, 2)
    starts = np.concatenate([[0], np.flatnonzero(tr.done)[:-1] + 1])
    np.testing.assert_array_equal(tr.state[starts, 0:2], tr.state[starts, 4:6])  # padding repeats frame 0
    np.testing.assert_allclose(tr.next_state[:, 0:4], tr.state[:, 2:6])  # frames shift by one
    # robot observations meet human data in Z: a target one state_scale from the centre is at distance 1
    robot = rep.state_to_z(np.array([187.5, 127.5] * 3))
    assert np.linalg.norm(robot[-2:]) == pytest.approx(1.0)


def test_trial_shorter_than_one_transition_is_skipped_with_a_count(fitted, trials):
    rep = fitted["psm-reach"]
    short = Trial(
        time=[0.0, rep.human_period_s / 3],
        position=[[0, 0, 0], [0.001, 0, 0]],
        orientation=None,
        force=None,
        torque=None,
        activity="blip",
        source="test",
    )
    with pytest.warns(UserWarning, match=r"skipped 2 of 3 trials"):
        tr = make_transitions([short, trials[0], short], PSM, rep, np.random.default_rng(0), counterfactual_copies=0)
    assert int(tr.done.sum()) == 1


def test_transitions_concatenate_and_validate():
    a = Transitions(np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(2), np.zeros((2, 3)), np.zeros((2, 3)), [0, 1])
    assert len(a + a) == 4 and len(Transitions.concatenate([a, a, a])) == 6
    with pytest.raises(ValueError, match="reward"):
        Transitions(np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(3), np.zeros((2, 3)), np.zeros((2, 3)), [0, 1])


def test_counterfactual_replays_follow_the_known_z_dynamics(fitted, trials):
    """Every demonstrated transition is replayed with a random in-bound action; s' and r follow from it."""
    for spec, frame_dim in ((PSM, 3), (ECM, 2)):
        rep = fitted[spec.name]
        demonstrated = make_transitions(trials, spec, rep, np.random.default_rng(3), counterfactual_copies=0)
        both = make_transitions(trials, spec, rep, np.random.default_rng(3), counterfactual_copies=2)
        n = len(demonstrated)
        assert len(both) == 3 * n
        np.testing.assert_array_equal(both.state[:n], demonstrated.state)
        replay = both.state[n:]
        np.testing.assert_array_equal(replay, np.concatenate([demonstrated.state] * 2))
        latest = slice(-frame_dim, None)
        np.testing.assert_allclose(both.next_state[n:, latest] - replay[:, latest], both.action[n:], atol=1e-5)
        # replayed rewards are the activity's, at the displaced point: off the path, at the replayed speed
        demonstrated_speed = np.linalg.norm(demonstrated.action, axis=1)
        replayed_speed = np.linalg.norm(both.action[n:], axis=1)
        np.testing.assert_allclose(
            both.reward[n:, 2], -np.abs(replayed_speed - np.tile(demonstrated_speed, 2)), atol=1e-5
        )
        assert np.all(both.reward[n:, 1] <= 1e-6) and np.mean(both.reward[n:, 1] < -1e-4) > 0.5
        known = make_transitions(
            trials, spec, rep, np.random.default_rng(3), counterfactual_copies=1, reward_families=KNOWN_REWARD
        )
        np.testing.assert_allclose(known.reward[:, 0], -np.linalg.norm(known.next_state[:, latest], axis=1), atol=1e-5)
        if spec.history > 1:  # older frames shift by one, as in a real step
            np.testing.assert_array_equal(both.next_state[n:, :-frame_dim], replay[:, frame_dim:])
        robot = rep.z_to_action(both.action[n:])
        assert np.all(robot >= spec.low - 1e-9) and np.all(robot <= spec.high + 1e-9)
        np.testing.assert_allclose(rep.action_to_z(robot), both.action[n:], atol=1e-5)
        assert not np.allclose(both.action[n : 2 * n], demonstrated.action)
    with pytest.raises(ValueError, match="counterfactual_copies"):
        make_transitions(trials, PSM, fitted["psm-reach"], np.random.default_rng(0), counterfactual_copies=-1)
