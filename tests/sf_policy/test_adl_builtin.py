"""The built-in (synthetic) activity set, its motor-control primitives, and augmentation/resampling."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import sf_policy.adl.builtin as builtin_module
from sf_policy.adl import (
    ADL_SETS,
    BUILTIN_ACTIVITIES,
    AugmentConfig,
    augment,
    builtin_dataset,
    held_out_accuracy,
    load_adl,
    resample,
)
from sf_policy.adl.motor_models import StrokeBuilder, minimum_jerk_profile, power_law_timing, tremor

REQUIRED = [
    "spoon-pick",
    "fork-spear",
    "measuring-cup-scoop-pour",
    "spoon-scoop-pour",
    "pizza-wheel",
    "hammer",
    "hand-wipe",
    "stir-cup",
    "place-object",
    "paint",
    "sweep",
]


@pytest.fixture(scope="module")
def dataset():
    return builtin_dataset(seed=0, trials_per_activity=20)


def test_names_sets_and_docstring(dataset):
    assert len(BUILTIN_ACTIVITIES) >= 32 and len(set(BUILTIN_ACTIVITIES)) == len(BUILTIN_ACTIVITIES)
    assert set(REQUIRED) <= set(BUILTIN_ACTIVITIES)
    for activities in ADL_SETS.values():
        assert set(activities) <= set(BUILTIN_ACTIVITIES)
    assert "SYNTHETIC STAND-IN" in builtin_module.__doc__
    assert dataset.activities() == list(BUILTIN_ACTIVITIES)
    assert all(len(dataset.trials(a)) == 20 for a in dataset.activities())
    assert len(load_adl("builtin").trials("hammer")) == 50
    with pytest.raises(ValueError, match="juggle"):
        dataset.trials("juggle")


def test_deterministic_per_seed_and_subset_stable(dataset):
    again = builtin_dataset(seed=0, trials_per_activity=20, activities=["stir-cup"])
    np.testing.assert_array_equal(again.trials("stir-cup")[7].position, dataset.trials("stir-cup")[7].position)
    other = builtin_dataset(seed=1, trials_per_activity=20, activities=["stir-cup"])
    assert not np.allclose(other.trials("stir-cup")[7].position[:50], dataset.trials("stir-cup")[7].position[:50])


def test_activities_are_kinematically_distinct(dataset):
    accuracy, per_activity = held_out_accuracy(dataset, test_fraction=0.3, seed=0)
    assert accuracy >= 0.9, per_activity


def test_trials_vary_and_carry_tremor(dataset):
    trials = dataset.trials("place-object")
    durations = [t.duration for t in trials]
    assert np.std(durations) > 0.02 and len({round(d, 3) for d in durations}) > 10
    # a held still segment is a pure tremor: its dominant frequency lies in 8-12 Hz and it is sub-millimetre
    still = trials[0].position[-15:] - trials[0].position[-15:].mean(axis=0)
    assert 0 < np.abs(still).max() < 1e-3
    wave = tremor(600, 60.0, np.random.default_rng(0), 2e-4)
    spectrum = np.abs(np.fft.rfft(wave[:, 0]))
    assert 8.0 <= np.fft.rfftfreq(600, 1 / 60.0)[np.argmax(spectrum)] <= 12.0


def test_minimum_jerk_and_ballistic_profiles():
    tau = np.linspace(0, 1, 101)
    s = minimum_jerk_profile(tau)
    assert s[0] == 0 and s[-1] == pytest.approx(1.0)
    speed = np.gradient(s, tau)
    assert np.argmax(speed) == 50 and speed[0] == pytest.approx(0, abs=1e-3)
    builder = StrokeBuilder([0, 0, 0.2], 60.0).strike([0, 0, 0.0], 0.2)
    position, _ = builder.result()
    strike_speed = np.abs(np.diff(position[:, 2]))
    assert np.argmax(strike_speed) == len(strike_speed) - 1  # fastest at impact


def test_two_thirds_power_law_on_an_ellipse():
    theta = np.linspace(0, 4 * np.pi, 2000)
    path = np.stack([0.1 * np.cos(theta), 0.03 * np.sin(theta), 0 * theta], axis=1)
    samples = power_law_timing(path, duration=4.0, rate=200.0, ramp_fraction=0.05)[100:-100]
    velocity = np.gradient(samples, axis=0) * 200.0
    acceleration = np.gradient(velocity, axis=0) * 200.0
    speed = np.linalg.norm(velocity, axis=1)
    curvature = np.linalg.norm(np.cross(velocity, acceleration), axis=1) / speed**3
    slope = np.polyfit(np.log(curvature), np.log(speed), 1)[0]
    assert slope == pytest.approx(-1.0 / 3.0, abs=0.03)


def test_augment_rotates_and_translates_whole_trials(dataset):
    trials = dataset.trials("hammer")[:4]
    out = augment(trials, np.random.default_rng(0), copies=2)
    assert len(out) == 12 and out[:4] == trials
    for copy in out[4:]:
        original = next(t for t in trials if copy.source.startswith(t.source))
        d_copy = np.linalg.norm(copy.position[:, None] - copy.position[None, ::10], axis=2)
        d_orig = np.linalg.norm(original.position[:, None] - original.position[None, ::10], axis=2)
        np.testing.assert_allclose(d_copy, d_orig, atol=1e-12)  # rigid motion
        assert not np.allclose(copy.position, original.position)
        # the tool orientation turns with the trajectory: relative rotations are preserved
        r_copy, r_orig = (Rotation.from_quat(t.orientation[:, [1, 2, 3, 0]]) for t in (copy, original))
        np.testing.assert_allclose(
            ((r_copy[0].inv() * r_copy) * (r_orig[0].inv() * r_orig).inv()).magnitude(), 0, atol=1e-9
        )
    same = augment(trials, np.random.default_rng(0), copies=2)
    np.testing.assert_array_equal(same[-1].position, out[-1].position)
    assert len(augment(trials, np.random.default_rng(0), config=AugmentConfig(copies=1, include_original=False))) == 4
    with pytest.raises(ValueError, match="copies"):
        augment(trials, np.random.default_rng(0), copies=-1)


def test_resample_to_a_period(dataset):
    trial = dataset.trials("draw-circle")[0]
    coarse = resample(trial, 0.1)
    np.testing.assert_allclose(np.diff(coarse.time), 0.1)
    assert coarse.time[-1] <= trial.time[-1] + 1e-12
    np.testing.assert_allclose(coarse.position[0], trial.position[0])
    k = 6  # 0.1 s is six 60 Hz samples
    np.testing.assert_allclose(coarse.position[1], trial.position[k], atol=1e-12)
    assert np.allclose(np.linalg.norm(coarse.orientation, axis=1), 1.0)
    with pytest.raises(ValueError, match="period"):
        resample(trial, 0.0)


def test_batched_augment_matches_transform_trial(dataset):
    from sf_policy.adl import transform_trial
    from sf_policy.adl.augment import _random_rotations

    trials = [t.replace(force=np.ones((len(t), 3))) if k == 1 else t for k, t in enumerate(dataset.trials("sweep")[:3])]
    trials[2] = trials[2].replace(orientation=None)
    out = augment(trials, np.random.default_rng(4), copies=2)
    rng = np.random.default_rng(4)
    rotations = _random_rotations(rng, 6, np.pi)
    translations = rng.normal(0.0, AugmentConfig().translation_std_m, size=(6, 3))
    for k in range(6):
        want = transform_trial(trials[k % 3], rotations[k], translations[k], f"aug{k // 3}")
        got = out[3 + k]
        assert got.source == want.source
        np.testing.assert_allclose(got.position, want.position, atol=1e-12)
        for name in ("orientation", "force", "torque"):
            if getattr(want, name) is None:
                assert getattr(got, name) is None
            elif name == "orientation":  # q and -q are the same rotation
                np.testing.assert_allclose(np.abs(np.sum(got.orientation * want.orientation, axis=1)), 1.0, atol=1e-12)
            else:
                np.testing.assert_allclose(getattr(got, name), getattr(want, name), atol=1e-12)
