"""Analytic dVRK kinematics: reference values, round trips, Jacobians, RCM, rules and bad input."""

import re

import numpy as np
import pytest

from dvrk_drake import kinematics as kin

# Check configurations and values computed from the dVRK DH tables (docs/sources.md; exact pi/2 offsets, 6 decimals).
PSM_REFERENCE = [
    ([0, 0, 0, 0, 0, 0], (0, 0, 0.0065), [[0, 1, 0], [1, 0, 0], [0, 0, -1]]),
    ([0, 0, 0.12, 0, 0, 0], (0, 0, -0.1135), [[0, 1, 0], [1, 0, 0], [0, 0, -1]]),
    ([0, 0, 0.1, 0, 0, 0], (0, 0, -0.0935), [[0, 1, 0], [1, 0, 0], [0, 0, -1]]),
    ([0.3, 0, 0.1, 0, 0, 0], (0.027631, 0, -0.089324), [[0, 0.955336, 0.29552], [1, 0, 0], [0, 0.29552, -0.955336]]),
    ([0, 0.3, 0.1, 0, 0, 0], (0, -0.027631, -0.089324), [[0, 1, 0], [0.955336, 0, -0.29552], [-0.29552, 0, -0.955336]]),
    (
        [0.1, -0.2, 0.15, 0.3, -0.4, 0.5],
        (0.014945, 0.031684, -0.138463),
        [[0.215278, 0.744777, 0.631635], [0.785018, -0.516705, 0.341705], [0.580863, 0.422283, -0.695898]],
    ),
]
ECM_REFERENCE = [
    ([0, 0, 0.1, 0], (0, 0, -0.1007), np.diag([1, -1, -1])),
    ([0, 0, 0.12, 0], (0, 0, -0.1207), np.diag([1, -1, -1])),
    ([0.3, 0, 0.1, 0], (0.029759, 0, -0.096202), [[0.955336, 0, 0.29552], [0, -1, 0], [0.29552, 0, -0.955336]]),
    (
        [0.2, -0.3, 0.15, 0.5],
        (0.028602, 0.044535, -0.141099),
        [[0.888237, -0.418345, 0.189796], [-0.458013, -0.838387, 0.29552], [0.035493, -0.349421, -0.936293]],
    ),
]


def random_psm(rng, count):
    lower, upper = (np.array(v) for v in kin.PSM_LIMITS)
    lower[2] = kin.PSM_INSERTION_MIN + 1e-4  # keep the 45 mm rule inactive
    return rng.uniform(lower, upper, (count, 6))


def random_ecm(rng, count):
    lower, upper = (np.array(v) for v in kin.ECM_LIMITS)
    lower[2] = kin.ECM_INSERTION_MIN + 1e-4
    return rng.uniform(lower, upper, (count, 4))


def test_contract_constants():
    assert kin.PSM_JOINTS == ("yaw", "pitch", "insertion", "roll", "wrist_pitch", "wrist_yaw")
    assert kin.ECM_JOINTS == ("yaw", "pitch", "insertion", "roll")
    np.testing.assert_allclose(kin.PSM_LIMITS[0], [-1.588, -0.925025, 0.0, -4.53786, -1.39626, -1.39626])
    np.testing.assert_allclose(kin.ECM_LIMITS[1], [1.5708, 1.1344, 0.255, 1.552])
    assert kin.PSM_JAW_LIMITS == (-0.698132, 1.39626)
    assert kin.PSM_INSERTION_MIN == pytest.approx(0.0606, abs=1e-12)
    assert kin.PSM_CARTESIAN_INSERTION_MIN == pytest.approx(0.0586, abs=1e-12)
    assert kin.ECM_INSERTION_MIN == pytest.approx(0.040)
    assert kin.PSM_JAW_TIP_OFFSET == pytest.approx(0.0102)
    with pytest.raises(ValueError):
        kin.PSM_LIMITS[0][0] = 0.0  # the tables are read-only


@pytest.mark.parametrize("q, position, rotation", PSM_REFERENCE)
def test_psm_forward_reference(q, position, rotation):
    X = kin.psm_forward(q)
    np.testing.assert_allclose(X[:3, 3], position, atol=1e-5)
    np.testing.assert_allclose(X[:3, :3], rotation, atol=1e-5)
    np.testing.assert_allclose(X[3], [0, 0, 0, 1])


@pytest.mark.parametrize("q, position, rotation", ECM_REFERENCE)
def test_ecm_forward_reference(q, position, rotation):
    X = kin.ecm_forward(q)
    np.testing.assert_allclose(X[:3, 3], position, atol=1e-5)
    np.testing.assert_allclose(X[:3, :3], rotation, atol=1e-5)


def test_psm_frames_reference():
    frames = kin.psm_frames([0, 0, 0, 0, 0, 0])
    assert frames.shape == (7, 4, 4)
    np.testing.assert_allclose(frames[0], np.eye(4))
    np.testing.assert_allclose(frames[3, :3, 3], (0, 0, 0.4318), atol=1e-12)
    np.testing.assert_allclose(frames[4, :3, 3], (0, 0, 0.0156), atol=1e-12)
    np.testing.assert_allclose(kin.psm_frames([0, 0, 0.1, 0, 0, 0])[4, :3, 3], (0, 0, -0.0844), atol=1e-12)
    # Control point = frame 6 origin, rotation frame 6 times T_tooltip.
    q = [0.1, -0.2, 0.15, 0.3, -0.4, 0.5]
    np.testing.assert_allclose(kin.psm_frames(q)[6] @ kin.PSM_TOOLTIP, kin.psm_forward(q), atol=1e-15)
    assert kin.ecm_frames(np.zeros((2, 4))).shape == (2, 5, 4, 4)


def test_jaw_tip_reference_and_round_trip():
    home = kin.psm_forward(kin.PSM_HOME)
    np.testing.assert_allclose(kin.psm_jaw_tip(kin.PSM_HOME)[:3, 3], (0, 0, -0.1237), atol=1e-12)
    np.testing.assert_allclose(kin.psm_jaw_tip(home), kin.psm_jaw_tip(kin.PSM_HOME))
    X = kin.psm_forward(random_psm(np.random.default_rng(1), 50))
    jaw = kin.psm_jaw_tip_from_control_point(X)
    np.testing.assert_allclose(np.linalg.norm(jaw[:, :3, 3] - X[:, :3, 3], axis=-1), 0.0102, atol=1e-12)
    np.testing.assert_allclose(kin.psm_control_point_from_jaw_tip(jaw), X, atol=1e-15)


def test_psm_round_trip_batch():
    q = random_psm(np.random.default_rng(0), 10_000)
    X = kin.psm_forward(q)
    assert X.shape == (10_000, 4, 4)
    q_back, adjusted = kin.psm_inverse(X, q_current=q, return_adjusted=True)
    assert not adjusted.any()
    assert np.abs(q_back - q).max() < 1e-9
    # Without q_current the roll comes back in (-pi, pi], the same pose modulo 2 pi.
    q_free = kin.psm_inverse(X)
    roll_difference = np.angle(np.exp(1j * (q_free[:, 3] - q[:, 3])))
    assert np.abs(roll_difference).max() < 1e-9
    assert np.abs(q_free[:, [0, 1, 2, 4, 5]] - q[:, [0, 1, 2, 4, 5]]).max() < 1e-9


def test_ecm_round_trip_batch():
    q = random_ecm(np.random.default_rng(0), 10_000)
    q_back = kin.ecm_inverse(kin.ecm_forward(q), q_current=q)
    assert np.abs(q_back - q).max() < 1e-9


def test_inverse_keeps_leading_batch_dims_and_single_pose():
    q = random_psm(np.random.default_rng(2), 12).reshape(3, 4, 6)
    assert kin.psm_inverse(kin.psm_forward(q), q).shape == (3, 4, 6)
    np.testing.assert_allclose(kin.psm_inverse(kin.psm_forward(q[0, 0]), q[0, 0]), q[0, 0], atol=1e-12)
    e = random_ecm(np.random.default_rng(2), 6).reshape(2, 3, 4)
    np.testing.assert_allclose(kin.ecm_inverse(kin.ecm_forward(e), e), e, atol=1e-12)


def test_single_configuration_paths_match_the_batch_paths():
    """The one-configuration fast paths (FK, jaw tip, PSM IK) give the batch results and the same errors."""
    rng = np.random.default_rng(12)
    q = rng.uniform(*kin.PSM_LIMITS, (300, 6))  # the whole range, rule-breaking insertions included
    e = rng.uniform(*kin.ECM_LIMITS, (100, 4))
    np.testing.assert_allclose(np.array([kin.psm_forward(x) for x in q]), kin.psm_forward(q), rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.array([kin.ecm_forward(x) for x in e]), kin.ecm_forward(e), rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.array([kin.psm_jaw_tip(x) for x in q]), kin.psm_jaw_tip(q), rtol=0, atol=1e-15)
    current = q + rng.normal(0.0, 0.2, q.shape)
    solved = errors = 0
    for X, near in zip(kin.psm_forward(q), current):
        try:
            batch, batch_adjusted = kin.psm_inverse(X[None], near[None], return_adjusted=True)
        except ValueError as error:  # e.g. a wrist at its 90 deg singularity
            with pytest.raises(ValueError, match=re.escape(str(error).split(" (")[0])):
                kin.psm_inverse(X, near)
            errors += 1
            continue
        single, adjusted = kin.psm_inverse(X, near, return_adjusted=True)
        np.testing.assert_allclose(single, batch[0], rtol=0, atol=1e-12)
        assert adjusted == batch_adjusted[0]
        solved += 1
    assert solved > 250 and errors > 0
    for bad, match in (
        (np.full((4, 4), np.nan), "finite"),
        (np.zeros((4, 4)), "bottom row"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), "proper rotation"),
        (np.eye(4), "within 0.001 m"),
    ):
        with pytest.raises(ValueError, match=match):
            kin.psm_inverse(bad)


def _psm_inverse_reference(X, q_current=None, apply_insertion_rule=True):
    """One pose's psm_inverse as computed before its float path: the single-pose geometry, then the batch
    path's numpy rules (roll unwrap, insertion rule, limits) on a 0-d batch."""
    current = kin._current(q_current, kin.PSM_MODEL, ())
    q = np.array(kin._psm_inverse_geometry_single(kin._single_pose(X))[0])
    lower, upper = kin.PSM_LIMITS
    q[..., 3] = kin._unwrap_roll(q[..., 3], None if current is None else current[..., 3], lower[3], upper[3])
    adjusted = np.zeros((), dtype=bool)
    if apply_insertion_rule:
        floor = kin.PSM_INSERTION_MIN
        raised = floor if current is None else np.where(current[2] < floor, np.maximum(current[2], q[2]), floor)
        new_insertion = np.where(q[..., 2] < floor, raised, q[..., 2])
        adjusted = new_insertion != q[..., 2]
        q[..., 2] = new_insertion
    return kin._check_limits(q, kin.PSM_MODEL, "psm_inverse"), adjusted


def _outcome(function, *args, **kwargs):
    try:
        return function(*args, **kwargs)
    except ValueError as error:
        return str(error)


def test_single_pose_inverse_is_bit_identical_to_its_numpy_reference():
    """The float path of psm_inverse (and psm_inverse_flat) against the numpy rules it replaces: the same
    bits, signed zeros included, and the same errors, over poses and current joints that exercise the roll
    unwrap (half turns), the insertion rule and the limits."""
    rng = np.random.default_rng(21)
    lower, upper = kin.PSM_LIMITS
    q = rng.uniform(lower, upper, (600, 6))
    q[::7, 2] = rng.uniform(0.0, kin.PSM_INSERTION_MIN, len(q[::7]))  # shallower than the rule
    q[::11, 3] = np.where(rng.uniform(size=len(q[::11])) < 0.5, lower[3], upper[3])  # roll on a limit
    q[::13] = [0.0, 0.0, 0.12, 0.0, 0.0, 0.0]  # exact zeros
    poses = kin.psm_forward(q)
    poses[::17, :3, 3] *= 3.0  # out of reach
    compared = 0
    for i, (X, joints) in enumerate(zip(poses, q)):
        current = joints + rng.normal(0.0, 0.3, 6)
        current[3] = joints[3] + (rng.integers(-1, 2) + 0.5) * 2 * np.pi * (1 - 1e-16 * rng.integers(-1, 2))
        if i % 5 == 0:
            current[2] = rng.uniform(0.0, kin.PSM_INSERTION_MIN)
        for near in (None, current, -0.0 * current):
            for rule in (True, False):
                expected = _outcome(_psm_inverse_reference, X, near, rule)
                got = _outcome(kin.psm_inverse, X, near, apply_insertion_rule=rule, return_adjusted=True)
                if isinstance(expected, str):
                    assert got == expected
                    continue
                assert got[0].tobytes() == expected[0].tobytes() and got[0].dtype == expected[0].dtype
                assert bool(got[1]) == bool(expected[1])
                flat = kin.psm_inverse_flat(X.ravel().tolist(), near, apply_insertion_rule=rule)
                assert flat.tobytes() == expected[0].tobytes()
                # The reach error the IK trusts: the true deviation of the returned joints' pose, or inf.
                with_error, error = kin.psm_inverse_flat_with_error(X.ravel().tolist(), near, apply_insertion_rule=rule)
                assert with_error.tobytes() == flat.tobytes()
                if np.isfinite(error):
                    assert error == pytest.approx(np.abs(kin.psm_forward(flat)[:3] - X[:3]).max(), abs=1e-15)
                    # and the chain it leaves for the per-tick FK is the joints' own, bit for bit
                    chain = np.array(kin._PSM_CHAINS[flat.tobytes()])
                    assert chain.tobytes() == np.array(kin._chain_single(kin.PSM_MODEL, flat.tolist())).tobytes()
                compared += 1
    assert compared > 2000
    for bad in (np.full(16, np.nan), np.zeros(16), np.diag([1.0, 1.0, -1.0, 1.0]).ravel()):
        assert _outcome(kin.psm_inverse_flat, bad.tolist()) == _outcome(kin.psm_inverse, bad.reshape(4, 4))
    with pytest.raises(ValueError, match="does not broadcast"):
        kin.psm_inverse(kin.psm_forward(q[0]), q[:2])


def test_float_chain_continues_from_a_frame_and_applies_the_tooltip_exactly():
    """A chain carried on from its frame k gives the bits of the chain from the RCM frame, and the tooltip
    rows the reach test compares are (==) those of the 4x4 product."""
    rng = np.random.default_rng(22)
    for arm, k in ((kin.PSM_MODEL, 3), (kin.ECM_MODEL, 2)):
        for joints in rng.uniform(arm.lower, arm.upper, (300, arm.dof)).tolist() + [[0.0] * arm.dof]:
            full = kin._chain_single(arm, joints)
            assert kin._chain_single(arm, joints[k:], k, kin._chain_single(arm, joints[:k])) == full
            assert kin._pose_rows_single(arm, full) == kin._forward_single(arm, joints)[:3].ravel().tolist()


def test_single_configuration_results_are_fresh_arrays():
    """FK and jaw tip of one configuration are memoised; each call still returns its own writable array."""
    q = np.array([0.1, -0.2, 0.15, 0.3, -0.4, 0.5])
    for function in (kin.psm_forward, kin.psm_jaw_tip):
        first = function(q)
        expected = first.copy()
        first[:] = 0.0
        again = function(q.copy())
        assert again.flags.writeable and again.tobytes() == expected.tobytes()
        np.testing.assert_allclose(function(q[None])[0], expected, rtol=0, atol=1e-15)


def test_roll_unwrapped_toward_current():
    q = np.array([0.1, -0.2, 0.15, 4.0, 0.3, -0.2])  # roll beyond pi, within +-260 deg
    X = kin.psm_forward(q)
    assert kin.psm_inverse(X)[3] == pytest.approx(4.0 - 2 * np.pi, abs=1e-12)
    assert kin.psm_inverse(X, q_current=[0, 0, 0.1, 3.5, 0, 0])[3] == pytest.approx(4.0, abs=1e-12)
    # The nearest turn would be 4.0 + 2 pi, outside the limits: the in-limit turn is taken.
    assert kin.psm_inverse(X, q_current=[0, 0, 0.1, 4.5 + 2.0, 0, 0])[3] == pytest.approx(4.0, abs=1e-12)


def test_psm_insertion_rule_as_dvrk():
    shallow = np.array([0.2, 0.1, 0.05, 0.3, 0.2, -0.1])
    X = kin.psm_forward(shallow)
    q, adjusted = kin.psm_inverse(X, return_adjusted=True)
    assert adjusted and q[2] == pytest.approx(kin.PSM_INSERTION_MIN)
    np.testing.assert_allclose(q[[0, 1, 3, 4, 5]], shallow[[0, 1, 3, 4, 5]], atol=1e-12)
    # Frame-4 (wrist-pitch point) distance from the RCM is then exactly 45 mm.
    assert np.linalg.norm(kin.psm_frames(q)[4, :3, 3]) == pytest.approx(0.045, abs=1e-12)
    # Measured insertion already shallower than the floor: command max(current, IK).
    current = shallow.copy()
    current[2] = 0.03
    assert kin.psm_inverse(X, q_current=current)[2] == pytest.approx(0.05, abs=1e-12)
    current[2] = 0.055
    assert kin.psm_inverse(X, q_current=current)[2] == pytest.approx(0.055, abs=1e-12)
    q_raw = kin.psm_inverse(X, apply_insertion_rule=False)
    np.testing.assert_allclose(q_raw, shallow, atol=1e-12)


def test_ecm_insertion_rule():
    q = np.array([0.1, 0.2, 0.02, 0.3])
    solved, adjusted = kin.ecm_inverse(kin.ecm_forward(q), return_adjusted=True)
    assert adjusted and solved[2] == pytest.approx(0.040)
    np.testing.assert_allclose(kin.ecm_inverse(kin.ecm_forward(q), apply_insertion_rule=False), q, atol=1e-12)


def test_ecm_misaligned_goal_needs_realign():
    X = kin.ecm_forward([0.2, -0.1, 0.12, 0.3])
    tilt = np.eye(4)
    tilt[:3, :3] = [[1, 0, 0], [0, np.cos(0.1), -np.sin(0.1)], [0, np.sin(0.1), np.cos(0.1)]]
    X_bad = X @ tilt
    with pytest.raises(ValueError, match="not along the scope"):
        kin.ecm_inverse(X_bad)
    q = kin.ecm_inverse(X_bad, realign=True)
    reached = kin.ecm_forward(q)
    np.testing.assert_allclose(reached[:3, 3], X[:3, 3], atol=1e-12)
    np.testing.assert_allclose(reached[:3, 2], X[:3, 3] / np.linalg.norm(X[:3, 3]), atol=1e-12)


def numerical_jacobian(forward, q, step=1e-7):
    X0 = forward(q)
    J = np.zeros((6, len(q)))
    for i in range(len(q)):
        dq = np.zeros(len(q))
        dq[i] = step
        Xp, Xm = forward(q + dq), forward(q - dq)
        J[:3, i] = (Xp[:3, 3] - Xm[:3, 3]) / (2 * step)
        dR = (Xp[:3, :3] - Xm[:3, :3]) / (2 * step) @ X0[:3, :3].T  # skew(omega)
        J[3:, i] = (dR[2, 1], dR[0, 2], dR[1, 0])
    return J


@pytest.mark.parametrize("arm", ["psm", "ecm"])
def test_jacobian_matches_finite_differences(arm):
    rng = np.random.default_rng(3)
    forward, jacobian, sample = {
        "psm": (kin.psm_forward, kin.psm_jacobian, random_psm),
        "ecm": (kin.ecm_forward, kin.ecm_jacobian, random_ecm),
    }[arm]
    qs = sample(rng, 20)
    J = jacobian(qs)
    assert J.shape == (20, 6, qs.shape[1])
    for q, J_q in zip(qs, J):
        np.testing.assert_allclose(J_q, numerical_jacobian(forward, q), atol=1e-7)


def test_shaft_passes_through_rcm():
    rng = np.random.default_rng(4)
    lower, upper = kin.PSM_LIMITS
    q = rng.uniform(lower, upper, (1000, 6))
    assert kin.shaft_distance_to_rcm(q).max() < 1e-6
    frames = kin.psm_frames(q)
    # The wrist-pitch point lies on the shaft at q3 - 0.0156 from the RCM.
    np.testing.assert_allclose(np.linalg.norm(frames[:, 4, :3, 3], axis=-1), np.abs(q[:, 2] - 0.0156), atol=1e-12)
    lower, upper = kin.ECM_LIMITS
    assert kin.shaft_distance_to_rcm(rng.uniform(lower, upper, (1000, 4)), arm="ecm").max() < 1e-6
    assert kin.point_line_distance((1, 0, 0), (1, 1, 0)) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="arm"):
        kin.shaft_distance_to_rcm(q, arm="mtm")


@pytest.mark.parametrize(
    "function, bad, match",
    [
        (kin.psm_forward, np.zeros(5), r"shape \(\.\.\., 6\)"),
        (kin.psm_forward, np.zeros((3, 7)), r"shape \(\.\.\., 6\)"),
        (kin.ecm_forward, np.zeros(6), r"shape \(\.\.\., 4\)"),
        (kin.psm_jacobian, [0, 0, np.nan, 0, 0, 0], "finite"),
        (kin.ecm_frames, [0, np.inf, 0.1, 0], "finite"),
        (kin.psm_forward, "abc", "numeric"),
        (kin.psm_inverse, np.eye(3), r"\(\.\.\., 4, 4\)"),
        (kin.ecm_inverse, np.full((4, 4), np.nan), "finite"),
        (kin.psm_inverse, np.diag([1.0, 1.0, 2.0, 1.0]), "rotation"),
        (kin.psm_inverse, np.diag([1.0, -1.0, 1.0, 1.0]), "rotation"),  # reflection, det -1
    ],
)
def test_bad_input_raises(function, bad, match):
    with pytest.raises(ValueError, match=match):
        function(bad)


def test_psm_inverse_refuses_near_rcm_and_out_of_reach():
    X = kin.psm_forward([0, 0, 0.1, 0, 0, 0])
    near = X.copy()
    near[:3, 3] = (0.0, 0.0, -0.0009)
    with pytest.raises(ValueError, match="within 0.001 m of the RCM"):
        kin.psm_inverse(near)
    far = X.copy()
    far[:3, 3] = (0.0, 0.0, -0.5)  # needs insertion 0.4 m > 0.24 m
    with pytest.raises(ValueError, match="insertion"):
        kin.psm_inverse(far)
    sideways = X.copy()
    sideways[:3, 3] = (0.0, 0.1, -0.02)  # shaft pitch about -79 deg, outside +-53 deg
    with pytest.raises(ValueError, match="joint 'pitch'"):
        kin.psm_inverse(sideways)
    # A batch with one bad pose fails as a whole and names its index.
    batch = np.stack([X, near, X])
    with pytest.raises(ValueError, match=r"batch index \(1,\)"):
        kin.psm_inverse(batch)
    with pytest.raises(ValueError, match="q_current"):
        kin.psm_inverse(X, q_current=np.zeros(4))


def test_psm_inverse_refuses_geometrically_unreachable_pose():
    # Tip x axis (minus the wrist-yaw axis) 3 deg off the line to the RCM: the wrist-pitch point
    # would have to be within 0.1 * sin(3 deg) = 5 mm of the tip, closer than the 9.1 mm link.
    angle = np.radians(3.0)
    X = np.eye(4)
    x_tip = np.array([np.sin(angle), 0.0, -np.cos(angle)])
    y_tip = np.array([0.0, 1.0, 0.0])
    X[:3, :3] = np.column_stack([x_tip, y_tip, np.cross(x_tip, y_tip)])
    X[:3, 3] = (0.0, 0.0, -0.1)
    with pytest.raises(ValueError, match="out of reach"):
        kin.psm_inverse(X, apply_insertion_rule=False)


def test_psm_inverse_refuses_wrist_beyond_limits():
    # Wrist pitch of 85 deg is geometrically fine but outside +-80 deg.
    X = kin.psm_forward([0.1, 0.1, 0.12, 0.2, np.radians(85), 0.1])
    with pytest.raises(ValueError, match="wrist_pitch"):
        kin.psm_inverse(X)


def test_ecm_inverse_refuses_bad_goals():
    X = kin.ecm_forward([0, 0, 0.1, 0])
    near = X.copy()
    near[:3, 3] = (0, 0, -5e-5)
    with pytest.raises(ValueError, match="within 0.0001 m"):
        kin.ecm_inverse(near)
    above = np.diag([1.0, 1.0, 1.0, 1.0])
    above[:3, 3] = (0, 0, 0.1)
    with pytest.raises(ValueError, match="out of reach"):
        kin.ecm_inverse(above, realign=True)
    deep = X.copy()
    deep[:3, 3] = (0, 0, -0.3)
    with pytest.raises(ValueError, match="insertion"):
        kin.ecm_inverse(deep)


def test_model_file_errors_name_the_field(tmp_path):
    import yaml

    data = yaml.safe_load(kin.MODEL_FILE.read_text())
    del data["psm"]["joints"][0]["upper"]
    broken = tmp_path / "broken.yaml"
    broken.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match="upper"):
        kin._load_model(broken)
    data = yaml.safe_load(kin.MODEL_FILE.read_text())
    data["ecm"]["joints"][1]["type"] = "spherical"
    broken.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match="revolute|prismatic"):
        kin._load_model(broken)


def test_benchmark_prints_json_last(capsys):
    import argparse
    import json

    from diagrams.benchmarks import kinematics as bench

    parser = argparse.ArgumentParser()
    bench.register(parser)
    args = parser.parse_args(["--batch", "20", "--repeats", "1", "--inner", "1", "--json"])
    assert bench.run(args) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["batch"] == 20
    assert result["psm"]["round_trip_max_error"] < 1e-9
    assert set(result["ecm"]) == {"round_trip_max_error", "forward", "inverse", "jacobian"}
    with pytest.raises(ValueError, match="--batch"):
        bench.run(parser.parse_args(["--batch", "0"]))


def test_float_path_positions_equal_the_pose_entries():
    """psm_control_point_position and psm_jaw_tip_position (the safety filter's and the task systems' per-tick
    FK) give the bits of psm_forward(q)[:3, 3] and psm_jaw_tip(q)[:3, 3]; anything but finite (6,) float64
    joints takes the validating path, errors included."""
    rng = np.random.default_rng(23)
    lower, upper = kin.PSM_LIMITS
    for q in rng.uniform(lower, upper, (500, 6)):
        assert np.array(kin.psm_control_point_position(q)).tobytes() == kin.psm_forward(q)[:3, 3].tobytes()
        assert np.array(kin.psm_jaw_tip_position(q)).tobytes() == kin.psm_jaw_tip(q)[:3, 3].tobytes()
    assert kin.psm_jaw_tip_position([0.0, 0.0, 0.12, 0.0, 0.0, 0.0]) == kin.psm_jaw_tip_position(
        np.array([0.0, 0.0, 0.12, 0.0, 0.0, 0.0])
    )
    with pytest.raises(ValueError, match="finite"):
        kin.psm_jaw_tip_position(np.full(6, np.nan))
    with pytest.raises(ValueError, match="finite"):
        kin.psm_control_point_position(np.full(6, np.nan))
