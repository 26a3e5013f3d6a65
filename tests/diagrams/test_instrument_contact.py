"""The analytic check sees the whole instrument (dvrk_drake.instrument_contact): its parts follow the joints and
jaw, its distances are exact, and a box the shaft passes through is touched in kinematic mode as Drake measures
it in multibody mode, where the distal capsule alone missed it."""

from __future__ import annotations

import numpy as np
import pytest

from diagrams.envs import DvrkTaskEnv
from dvrk_drake import kinematics
from dvrk_drake.instrument_contact import psm_instrument_points, segment_box_distance, swept_parts_touch_boxes


def sampled_distances(starts, ends, boxes, samples=20001):
    """Distance of each segment to each box over `samples` points along it: an upper bound of the exact one."""
    t = np.linspace(0.0, 1.0, samples)[:, None]
    result = np.empty((len(boxes), len(starts)))
    for i, box in enumerate(boxes):
        c, s = np.cos(box[6]), np.sin(box[6])
        rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        for j, (a, b) in enumerate(zip(starts, ends)):
            outside = np.maximum(np.abs((a + t * (b - a) - box[:3]) @ rotation) - box[3:6], 0.0)
            result[i, j] = np.sqrt(np.min(np.sum(outside * outside, axis=1)))
    return result


def random_boxes(rng, count):
    return np.concatenate(
        (rng.uniform(-0.05, 0.05, (count, 3)), rng.uniform(0.001, 0.03, (count, 3)), rng.uniform(-3, 3, (count, 1))),
        axis=1,
    )


def segment_box_distances(starts, ends, boxes) -> np.ndarray:
    """segment_box_distance of each segment (S) to each box (B): (B, S)."""
    return np.array([[segment_box_distance(a, b, box) for a, b in zip(starts, ends)] for box in boxes])


def test_segment_box_distances_are_exact():
    rng = np.random.default_rng(0)
    for trial in range(40):
        boxes = random_boxes(rng, 3)
        starts = rng.uniform(-0.08, 0.08, (4, 3))
        ends = starts + rng.uniform(-0.1, 0.1, (4, 3))
        if trial % 4 == 0:
            ends[:, :2] = starts[:, :2]  # vertical: parallel to two of the box's faces
        exact = segment_box_distances(starts, ends, boxes)
        sampled = sampled_distances(starts, ends, boxes)
        # Never above the truth, and within the sampling's resolution of it.
        assert np.all(exact <= sampled + 1e-12)
        assert np.all(sampled - exact <= 1e-4 * np.linalg.norm(ends - starts, axis=1) + 1e-12)
    inside = segment_box_distances(np.zeros((1, 3)), np.ones((1, 3)), np.array([[0.5, 0.5, 0.5, 0.1, 0.1, 0.1, 0.0]]))
    assert inside.tolist() == [[0.0]]


def test_the_swept_check_is_the_exact_test_at_every_sampled_position():
    rng = np.random.default_rng(1)
    touching = 0
    for trial in range(300):
        boxes = random_boxes(rng, 3)
        before = rng.uniform(-0.06, 0.06, (5, 3))
        after = before + rng.uniform(-0.01, 0.01, (5, 3))
        if trial % 3 == 0:  # an adaptor far above, as on the arm
            before[0, 2] += 0.3
            after[0, 2] += 0.3
        radii = rng.uniform(0.001, 0.006, 4)
        points = before + np.linspace(0.0, 1.0, 5)[:, None, None] * (after - before)
        starts, ends = points[:, [0, 1, 2, 2]].reshape(-1, 3), points[:, [1, 2, 3, 4]].reshape(-1, 3)
        expected = np.any(segment_box_distances(starts, ends, boxes) < np.tile(radii, 5), axis=1)
        got = swept_parts_touch_boxes(before.tolist(), after.tolist(), radii.tolist(), boxes.tolist(), 5)
        assert got == expected.tolist()
        touching += int(expected.sum())
    assert 100 < touching < 800  # both outcomes are exercised


def test_the_parts_follow_the_joints_and_the_fingers_open_with_the_jaw():
    q = np.array([0.1, -0.2, 0.12, 0.3, 0.2, -0.1])
    frames = kinematics.psm_frames(q)
    adaptor, wrist, wrist_yaw, finger_1, finger_2 = (np.array(p) for p in psm_instrument_points(q, 0.0))
    np.testing.assert_allclose(adaptor, frames[3][:3, 3], atol=1e-12)
    np.testing.assert_allclose(wrist, frames[4][:3, 3], atol=1e-12)
    np.testing.assert_allclose(wrist_yaw, frames[6][:3, 3], atol=1e-12)
    np.testing.assert_allclose(finger_1, kinematics.psm_jaw_tip_position(q), atol=1e-12)
    np.testing.assert_allclose(finger_2, finger_1, atol=1e-12)
    opened = [np.array(p) for p in psm_instrument_points(q, 0.8)]
    length = kinematics.PSM_JAW_TIP_OFFSET
    assert np.linalg.norm(opened[3] - opened[2]) == pytest.approx(length)
    assert np.linalg.norm(opened[3] - opened[4]) == pytest.approx(2 * length * np.sin(0.4))
    # The fingers turn in the plane normal to the wrist-yaw axis.
    assert abs(np.dot(opened[3] - opened[4], frames[6][:3, 2])) < 1e-12
    with pytest.raises(ValueError, match="6 finite PSM joint values"):
        psm_instrument_points([0.0] * 5, 0.0)


def collision_with_the_wall_around_the_shaft(mode, instrument_contact):
    """psm-reach-around with its wall moved onto the shaft, its centre 35 mm above the wrist (its bottom clear of
    the wrist, the fingers and the distal capsule); one step that holds the arm still. Returns whether that
    step was a collision."""
    env = DvrkTaskEnv("psm-reach-around", mode=mode, normalize=False)
    task = env.task
    task.config.instrument_contact = instrument_contact
    env.reset(seed=3)
    tip = task.jaw_tip()
    adaptor, wrist = (np.array(p) for p in task.task_system.instrument.points(task.start_joints(tip), 0.0)[:2])
    wall = task.boxes()[0].copy()
    wall[:3] = wrist + 0.035 * (adaptor - wrist) / np.linalg.norm(adaptor - wrist)
    assert wall[2] - wall[5] > tip[2] + 0.01 + task.config.tool_radius  # above the distal capsule
    task.start_episode(np.random.default_rng(0), tip, task.goal(), task.gauze(), [wall])
    _, _, _, _, info = env.step(np.zeros(env.action_space.shape))
    env.close()
    return bool(info["collision"])


def test_a_wall_the_shaft_passes_through_is_touched_as_drake_measures_it():
    assert collision_with_the_wall_around_the_shaft("multibody", "whole")  # SceneGraph's measured contact
    assert collision_with_the_wall_around_the_shaft("kinematic", "whole")
    assert not collision_with_the_wall_around_the_shaft("kinematic", "distal")  # what the old check missed
