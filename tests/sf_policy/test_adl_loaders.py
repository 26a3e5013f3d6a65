"""DIM and EgoDex loaders: files written in each layout load back to the same trajectories, hand-centred
EgoDex-style copies of built-in trials load back a hand's offset from the tool; bad input is named by file,
line or key."""

import numpy as np
import pytest

from sf_policy.adl import (
    Dataset,
    DimSchema,
    HandPostureConfig,
    builtin_dataset,
    load_adl,
    load_dim,
    load_egodex,
    write_dim,
    write_egodex_file,
    write_egodex_style,
)


@pytest.fixture(scope="module")
def small_dataset():
    source = builtin_dataset(seed=5, trials_per_activity=3, activities=["spoon-pick", "hammer"])
    rng = np.random.default_rng(0)
    with_wrench = {
        a: [
            t.replace(force=rng.normal(size=(len(t), 3)), torque=rng.normal(size=(len(t), 3)) * 0.1)
            for t in source.trials(a)
        ]
        for a in source.activities()
    }
    return Dataset(with_wrench, "test")


def _same_rotation(q1, q2):
    return np.allclose(np.abs(np.sum(q1 * q2, axis=1)), 1.0, atol=1e-9)


def _assert_same_trials(loaded: Dataset, original: Dataset, atol=1e-12, wrench=True):
    assert loaded.activities() == sorted(original.activities())
    for activity in original.activities():
        got, want = loaded.trials(activity), original.trials(activity)
        assert len(got) == len(want)
        for g, w in zip(got, want):
            np.testing.assert_allclose(g.time, w.time, atol=atol)
            np.testing.assert_allclose(g.position, w.position, atol=atol)
            assert _same_rotation(g.orientation, w.orientation)
            if wrench:
                np.testing.assert_allclose(g.force, w.force, atol=atol)
                np.testing.assert_allclose(g.torque, w.torque, atol=atol)
            assert g.activity == activity


def test_dim_round_trip_default_layout(tmp_path, small_dataset):
    write_dim(small_dataset, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hammer", "spoon-pick"]
    loaded = load_adl(f"dim:{tmp_path}")
    _assert_same_trials(loaded, small_dataset)
    assert loaded.trials("hammer")[0].source.endswith("hammer/trial_0000.csv")


def test_dim_round_trip_other_schema(tmp_path, small_dataset):
    schema = DimSchema(
        file_glob="*.txt",
        delimiter=None,
        header_lines=2,
        time_column=6,
        position_columns=(0, 1, 2),
        orientation="euler",
        orientation_columns=(3, 4, 5),
        euler_sequence="ZYX",
        euler_degrees=True,
        force_columns=None,
        torque_columns=None,
        length_unit="mm",
        time_unit="ms",
    )
    write_dim(small_dataset, tmp_path, schema)
    _assert_same_trials(load_dim(tmp_path, schema), small_dataset, atol=1e-9, wrench=False)


def test_dim_named_columns_and_header_units(tmp_path):
    folder = tmp_path / "pour"
    folder.mkdir()
    rows = "\n".join(f"{0.1 * k},{10 * k},{5},{-3},1,0,0,0" for k in range(5))
    (folder / "a.csv").write_text("t,x[cm],y[cm],z[cm],qw,qx,qy,qz\n" + rows + "\n")
    schema = DimSchema(
        time_column="t",
        position_columns=("x[cm]", "y[cm]", "z[cm]"),
        orientation_columns=("qw", "qx", "qy", "qz"),
        force_columns=None,
        torque_columns=None,
        length_unit="cm",
    )
    trial = load_dim(tmp_path, schema).trials("pour")[0]
    np.testing.assert_allclose(trial.position[2], [0.2, 0.05, -0.03])
    with pytest.raises(ValueError, match=r"a\.csv: line 1: column 'x\[cm\]' says 'cm'.*'mm'"):
        load_dim(tmp_path, DimSchema(**{**schema.__dict__, "length_unit": "mm"}))
    with pytest.raises(ValueError, match=r"a\.csv: line 1: missing column 'fx'"):
        load_dim(tmp_path, DimSchema(**{**schema.__dict__, "force_columns": ("fx", "fy", "fz")}))


def _write_default(tmp_path, small_dataset):
    write_dim(small_dataset.subset(["spoon-pick"]), tmp_path)
    return tmp_path / "spoon-pick" / "trial_0001.csv"


def test_dim_truncated_file_names_file_and_line(tmp_path, small_dataset):
    file = _write_default(tmp_path, small_dataset)
    text = file.read_text().rstrip("\n")
    file.write_text(text[: text.rfind(",")] + "\n")
    lines = len(file.read_text().splitlines())
    with pytest.raises(ValueError, match=rf"trial_0001\.csv: line {lines}: 13 fields, expected at least 14"):
        load_dim(tmp_path)


def test_dim_nan_row_names_file_line_and_column(tmp_path, small_dataset):
    file = _write_default(tmp_path, small_dataset)
    lines = file.read_text().splitlines()
    fields = lines[7].split(",")
    fields[2] = "nan"
    lines[7] = ",".join(fields)
    file.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"trial_0001\.csv: line 8: column 2 \(position\[1\]\) is 'nan'"):
        load_dim(tmp_path)


def test_dim_missing_columns_empty_folders_and_mixed_units(tmp_path, small_dataset):
    file = _write_default(tmp_path, small_dataset)
    with pytest.raises(ValueError, match="expected at least 20"):
        load_dim(tmp_path, DimSchema(torque_columns=(17, 18, 19)))
    with pytest.raises(ValueError, match="has no trial files matching"):
        load_dim(tmp_path, DimSchema(file_glob="*.tsv"))
    (tmp_path / "empty-motion").mkdir()
    with pytest.raises(ValueError, match="empty-motion has no trial files"):
        load_dim(tmp_path)
    (tmp_path / "empty-motion").rmdir()
    # one trial written in millimetres among metre files
    mm = [
        ",".join(f if i not in (1, 2, 3) else repr(float(f) * 1000.0) for i, f in enumerate(line.split(",")))
        for line in file.read_text().splitlines()[1:]
    ]
    file.write_text(file.read_text().splitlines()[0] + "\n" + "\n".join(mm) + "\n")
    with pytest.raises(ValueError, match=r"trial_0001\.csv: positions span .* m after converting from 'm'"):
        load_dim(tmp_path)
    with pytest.raises(ValueError, match="mixed length units"):
        load_dim(tmp_path, DimSchema(max_extent_m=1e9))
    with pytest.raises(ValueError, match="not a folder"):
        load_dim(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="length_unit"):
        DimSchema(length_unit="furlong")


def _write_egodex(root, dataset, confidence=None):
    for activity in dataset.activities():
        for index, trial in enumerate(dataset.trials(activity)):
            write_egodex_file(
                root / "part1" / activity / f"{index}.hdf5",
                trial.replace(time=np.arange(len(trial)) / 30),
                confidence=confidence,
                description=f"{activity} number {index}",
            )


def test_egodex_round_trip(tmp_path, small_dataset):
    plain = Dataset(
        {
            a: [t.replace(force=None, torque=None, time=np.arange(len(t)) / 30.0) for t in small_dataset.trials(a)]
            for a in small_dataset.activities()
        },
        "test",
    )
    _write_egodex(tmp_path, plain)
    loaded = load_adl(f"egodex:{tmp_path}")
    _assert_same_trials(loaded, plain, atol=1e-9, wrench=False)
    assert loaded.trials("hammer")[1].description == "hammer number 1"


def test_egodex_low_confidence_drop_or_interpolate(tmp_path, small_dataset):
    trial = small_dataset.trials("spoon-pick")[0]
    confidence = np.ones(len(trial))
    confidence[10:20] = 0.1
    write_egodex_file(tmp_path / "task" / "0.hdf5", trial, confidence=confidence)
    dropped = load_egodex(tmp_path, low_confidence="drop", threshold=0.5).trials("task")[0]
    assert len(dropped) == len(trial) - 10
    np.testing.assert_allclose(dropped.time[9:11], [9 / 30, 20 / 30])
    filled = load_egodex(tmp_path, low_confidence="interpolate").trials("task")[0]
    assert len(filled) == len(trial)
    expected = trial.position[9] + (trial.position[20] - trial.position[9]) * (15 - 9) / 11
    np.testing.assert_allclose(filled.position[15], expected, atol=1e-12)
    np.testing.assert_allclose(filled.position[:10], trial.position[:10], atol=1e-12)
    assert len(load_egodex(tmp_path, threshold=0.05).trials("task")[0]) == len(trial)


def test_egodex_bad_input_names_file_and_key(tmp_path, small_dataset):
    trial = small_dataset.trials("spoon-pick")[0]
    write_egodex_file(tmp_path / "task" / "0.hdf5", trial)
    with pytest.raises(
        ValueError,
        match=r"0\.hdf5: unknown joint 'leftPinkyTip' \(no key 'transforms/leftPinkyTip'\)"
        r".*rightThumbTip",
    ):
        load_egodex(tmp_path, joint="leftPinkyTip")
    with pytest.raises(ValueError, match="low_confidence"):
        load_egodex(tmp_path, low_confidence="guess")
    (tmp_path / "task" / "1.hdf5").write_bytes(b"\x89HDF\r\n")  # truncated
    with pytest.raises(ValueError, match=r"1\.hdf5: not a readable HDF5 file"):
        load_egodex(tmp_path)
    (tmp_path / "task" / "1.hdf5").unlink()
    write_egodex_file(tmp_path / "task" / "2.hdf5", trial, confidence=np.zeros(len(trial)))
    with pytest.warns(UserWarning, match="skipped 1 of 2 files"):
        assert len(load_egodex(tmp_path)) == 1
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match="no <task>/<i>.hdf5 files"):
        load_egodex(empty)


def test_load_adl_spec_errors():
    for bad in ("dim:", "zip:/tmp", "", 3):
        with pytest.raises(ValueError, match="spec"):
            load_adl(bad)


def test_dim_empty_file_is_named(tmp_path):
    (tmp_path / "wipe").mkdir()
    (tmp_path / "wipe" / "t0.csv").write_text("time,x,y,z\n")
    with pytest.raises(ValueError, match=r"t0\.csv: no data lines after 1 header line"):
        load_dim(tmp_path)


def test_dim_bytes_that_are_not_utf8_name_file_and_line(tmp_path, small_dataset):
    file = _write_default(tmp_path, small_dataset)
    lines = file.read_bytes().split(b"\n")
    lines[4] = lines[4][:3] + b"\xff\xfe" + lines[4][3:]
    file.write_bytes(b"\n".join(lines))
    with pytest.raises(ValueError, match=r"trial_0001\.csv: line 5: not UTF-8 text"):
        load_dim(tmp_path)


def test_egodex_undecodable_datasets_and_attributes_name_file_and_key(tmp_path, small_dataset):
    import h5py

    trial = small_dataset.trials("spoon-pick")[0]
    path = tmp_path / "task" / "0.hdf5"
    write_egodex_file(path, trial)
    with h5py.File(path, "a") as handle:  # text where numbers belong
        del handle["transforms/rightThumbTip"]
        handle["transforms/rightThumbTip"] = np.array([b"not", b"numbers"])
    with pytest.raises(ValueError, match=r"0\.hdf5: cannot decode transforms/rightThumbTip"):
        load_egodex(tmp_path)
    write_egodex_file(path, trial)
    with h5py.File(path, "a") as handle:
        handle.attrs["llm_description"] = np.void(b"\xff\xfe\xfa")
        handle.attrs["which_llm_description"] = b"\xff"
    with pytest.raises(ValueError, match=r"0\.hdf5: cannot decode the description attributes"):
        load_egodex(tmp_path)
    write_egodex_file(path, trial)
    with h5py.File(path, "a") as handle:  # a dataset where the group belongs
        del handle["transforms"]
        handle["transforms"] = np.zeros(3)
    with pytest.raises(ValueError, match=r"0\.hdf5: missing group 'transforms'"):
        load_egodex(tmp_path)


def test_egodex_style_files_load_back_hand_centred(tmp_path):
    import h5py

    config = HandPostureConfig(low_confidence_fraction=0.2)
    written = write_egodex_style(tmp_path, ["spoon-pick"], trials_per_activity=2, seed=0, config=config)
    assert written["files"] == 2
    with h5py.File(tmp_path / "spoon-pick" / "0.hdf5", "r") as handle:
        frames = handle["transforms/rightThumbTip"].shape[0]
        assert set(handle["transforms"]) == {"camera", "rightThumbTip", "rightIndexFingerTip", "rightHand"}
    hand = load_adl(f"egodex:{tmp_path}")
    tool = builtin_dataset(seed=0, trials_per_activity=2, activities=["spoon-pick"])
    thumb, tip = hand.trials("spoon-pick")[0], tool.trials("spoon-pick")[0]
    assert 1.0 / np.median(np.diff(thumb.time)) == pytest.approx(30.0)
    tip_at = np.stack([np.interp(thumb.time, tip.time, tip.position[:, k]) for k in range(3)], axis=1)
    offset = np.linalg.norm(thumb.position - tip_at, axis=1)
    # the thumb is held a hand-posture offset (about 9 cm) away from the tool tip, not on it
    assert 0.05 < np.median(offset) < 0.15
    assert len(thumb) < frames  # the low-confidence frames were dropped by the real loader
