"""EgoDex's grasp channel: the aperture rule that reads a held object off the thumb-index distance, and the
loader filling Trial.grip / Trial.held from files that hold both finger tips, so a grasp task can pretrain
on them."""

import h5py
import numpy as np
import pytest

from sf_policy.adl import (
    ApertureGraspRule,
    aperture_grasp_channel,
    builtin_dataset,
    load_egodex,
    make_transitions,
    read_egodex_file,
    resample,
    write_egodex_file,
)
from sf_policy.adl.representation import Representation
from sf_policy.adl.rewards import ACTIVITY_REWARDS, task_families
from tests.sf_policy.test_adl_grasp import grasp_spec

OBJECT_M, WIDEST_M = 0.03, 0.09  # aperture on the object and at the widest, for writing built-in grips
FRAME_S = 1.0 / 30.0


def _ramp(start, end, frames):
    return np.linspace(start, end, frames, endpoint=False)


def _reach_grasp_release(rng, jitter_m=0.0015):
    """Rest, open to the widest, close on a 35 mm object, hold, open to release and stay open (m)."""
    aperture = np.concatenate(
        [
            np.full(10, 0.04),
            _ramp(0.04, 0.09, 15),
            _ramp(0.09, 0.035, 10),
            np.full(30, 0.035),
            _ramp(0.035, 0.08, 10),
            np.full(20, 0.08),
        ]
    )
    return aperture + rng.normal(0.0, jitter_m, aperture.shape)


def _runs(held):
    """(start, end) of each run of held frames."""
    edges = np.flatnonzero(np.diff(np.r_[0.0, held, 0.0]))
    return list(zip(edges[::2], edges[1::2]))


def test_the_rule_finds_one_grasp_through_tracking_jitter():
    aperture = _reach_grasp_release(np.random.default_rng(3))
    grip, held = aperture_grasp_channel(aperture)
    (start, end), *others = _runs(held)
    assert others == []
    # held from the end of the closure (frames 25-34) until the release opening (frames 65-74)
    assert 30 <= start <= 36 and 64 <= end <= 68
    assert abs(np.median(grip[held > 0])) < 0.05  # 0 is the aperture on the object
    assert grip.max() == 1.0 and grip[10:25].max() > 0.8  # 1 is the widest, reached while opening
    assert ((grip >= 0) & (grip <= 1)).all()


def test_the_rule_sees_no_grasp_in_a_small_opening_nor_an_object_already_in_hand():
    rng = np.random.default_rng(4)
    small = np.concatenate([np.full(10, 0.04), _ramp(0.04, 0.05, 10), _ramp(0.05, 0.04, 10), np.full(10, 0.04)])
    _, held = aperture_grasp_channel(small + rng.normal(0.0, 0.001, small.shape))
    assert not held.any()  # a 10 mm opening is below min_opening_m (15 mm)
    in_hand = np.concatenate([np.full(30, 0.035), _ramp(0.035, 0.08, 10), np.full(10, 0.08)])
    grip, held = aperture_grasp_channel(in_hand)
    assert not held.any()  # a closed hand at the first frame may be empty: nothing says it holds anything
    assert grip[0] == 0.0 and grip[-1] == 1.0
    _, held = aperture_grasp_channel(_reach_grasp_release(rng), ApertureGraspRule(min_opening_m=0.06))
    assert not held.any()  # the 55 mm opening falls short of a stricter rule


def test_the_rule_refuses_bad_values():
    with pytest.raises(ValueError, match="ApertureGraspRule.hold_band_m: expected less than min_opening_m"):
        ApertureGraspRule(min_opening_m=0.01, hold_band_m=0.02)
    with pytest.raises(ValueError, match="ApertureGraspRule.min_opening_m: expected a positive length"):
        ApertureGraspRule(min_opening_m=float("nan"))
    with pytest.raises(ValueError, match="aperture: expected finite values"):
        aperture_grasp_channel(np.array([0.04, np.nan, 0.05]))


@pytest.fixture(scope="module")
def tong_picks():
    """Built-in reach-to-grasp trials at EgoDex's frame rate."""
    trials = builtin_dataset(seed=2, trials_per_activity=3, activities=["tong-pick"]).trials("tong-pick")
    return [resample(trial, FRAME_S) for trial in trials]


def _write_with_aperture(root, trials):
    for index, trial in enumerate(trials):
        aperture = OBJECT_M + trial.grip * (WIDEST_M - OBJECT_M)
        write_egodex_file(
            root / "tong-pick" / f"{index}.hdf5", trial.replace(time=np.arange(len(trial)) * FRAME_S), aperture=aperture
        )


def test_built_in_grasps_written_as_egodex_load_back_with_their_channel(tmp_path, tong_picks):
    _write_with_aperture(tmp_path, tong_picks)
    loaded = load_egodex(tmp_path).trials("tong-pick")
    for got, want in zip(loaded, tong_picks, strict=True):
        np.testing.assert_allclose(got.position, want.position, atol=1e-12)
        assert got.has_grasp
        # the rule's held agrees with the generator's on all but a few frames about the grasp and the release
        assert (got.held == want.held).mean() >= 0.9
        assert abs(int(np.argmax(got.held)) - int(np.argmax(want.held))) <= 6
        np.testing.assert_allclose(got.grip, want.grip, atol=0.02)
    # a grasp task pretrains on them: the grasp Z and its rewards
    spec = grasp_spec()
    families = task_families(ACTIVITY_REWARDS, grasp=True)
    transitions = make_transitions(
        loaded, spec, Representation().fit(loaded, spec), np.random.default_rng(0), reward_families=families
    )
    assert transitions.state.shape[1] == 5 and transitions.reward.shape[1] == len(families)
    assert transitions.state[:, 4].max() == 1.0  # some states hold the object


def test_grasp_mode_auto_true_false(tmp_path, tong_picks):
    _write_with_aperture(tmp_path / "with", tong_picks[:1])
    with_tips = tmp_path / "with" / "tong-pick" / "0.hdf5"
    assert read_egodex_file(with_tips, "tong-pick", grasp=False).grip is None
    no_tips = write_egodex_file(
        tmp_path / "without" / "tong-pick" / "0.hdf5", tong_picks[0].replace(grip=None, held=None)
    )
    assert read_egodex_file(no_tips, "tong-pick").grip is None  # 'auto' without the index tip: no channel
    with pytest.raises(ValueError, match=r"0\.hdf5: grasp=True needs \('rightThumbTip', 'rightIndexFingerTip'\)"):
        read_egodex_file(no_tips, "tong-pick", grasp=True)
    with pytest.raises(ValueError, match="grasp: expected one of"):
        read_egodex_file(with_tips, "tong-pick", grasp=1)
    with pytest.raises(ValueError, match="aperture: needs a thumb-tip joint"):
        write_egodex_file(tmp_path / "x.hdf5", tong_picks[0], joint="rightHand", aperture=np.zeros(len(tong_picks[0])))


def test_an_untrusted_finger_tip_keeps_the_joints_frames_and_is_filled(tmp_path, tong_picks):
    _write_with_aperture(tmp_path, tong_picks[:1])
    path = tmp_path / "tong-pick" / "0.hdf5"
    frames = len(tong_picks[0])
    plain = read_egodex_file(path, "tong-pick")
    confidence = np.ones(frames)
    confidence[20] = 0.1
    with h5py.File(path, "a") as handle:
        handle.create_dataset("confidences/rightIndexFingerTip", data=confidence)
    patched = read_egodex_file(path, "tong-pick")
    np.testing.assert_array_equal(patched.position, plain.position)  # the thumb's frames, all of them
    aperture = OBJECT_M + tong_picks[0].grip * (WIDEST_M - OBJECT_M)
    filled = 0.5 * (aperture[19] + aperture[21])
    closed = float(np.median(aperture[plain.held > 0]))
    np.testing.assert_allclose(patched.grip[20], (filled - closed) / (aperture.max() - closed), atol=1e-9)
    with h5py.File(path, "a") as handle:
        handle["confidences/rightIndexFingerTip"][...] = 0.1
    assert not read_egodex_file(path, "tong-pick").has_grasp  # 'auto': no trusted finger tip, no channel
    assert read_egodex_file(path, "tong-pick", grasp=True) is None  # required: the file is unusable
    with pytest.warns(UserWarning, match="skipped 1 of 1 files .* rightThumbTip and its finger tips"):
        with pytest.raises(ValueError, match="no usable trial"):
            load_egodex(tmp_path, grasp=True)
    with h5py.File(path, "a") as handle:
        del handle["transforms/rightIndexFingerTip"]
        handle.create_dataset("transforms/rightIndexFingerTip", data=np.repeat(np.eye(4)[None], frames - 1, axis=0))
    with pytest.raises(ValueError, match=f"transforms/rightIndexFingerTip has {frames - 1} frames, expected {frames}"):
        read_egodex_file(path, "tong-pick")
