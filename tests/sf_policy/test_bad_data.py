"""Bad data at the learning side's boundaries, table by table: ADL trials and recordings, transitions files,
checkpoints and the numbers agents are given. Each is refused with a ValueError naming the file or field and
the value; none is accepted silently, none raises anything else, none blocks on a FIFO."""

from __future__ import annotations

import io
import os
import pickle

import numpy as np
import pytest
import torch

from sf_policy.adl import Transitions
from sf_policy.adl.dim import load_dim
from sf_policy.adl.recorded import read_pose_csv
from sf_policy.adl.trial import Trial
from sf_policy.checkpoint import load_checkpoint, tensor_digest
from sf_policy.validation import finite_array

T = np.linspace(0.0, 1.0, 5)
P = np.zeros((5, 3))


def _trial(**changes):
    values = dict(time=T, position=P, orientation=None, force=None, torque=None, activity="reach", source="test")
    values.update(changes)
    return Trial(**values)


TRIALS = {  # name: (fields, message)
    "position 1e300 m": ({"position": np.full((5, 3), 1e300)}, r"Trial\.position \(test\): row 0 .* within ±1000 m"),
    "position NaN": ({"position": np.full((5, 3), np.nan)}, r"Trial\.position \(test\): non-finite value in row 0"),
    "positions as strings": ({"position": np.full((5, 3), "0.1")}, r"Trial\.position \(test\): expected real numbers"),
    "positions as booleans": ({"position": np.ones((5, 3), bool)}, r"expected real numbers, got dtype bool"),
    "time running backwards": ({"time": T[::-1]}, r"Trial\.time \(test\): expected strictly increasing"),
    "time repeated": ({"time": np.zeros(5)}, r"strictly increasing"),
    "time in microseconds": ({"time": T * 1e6}, r"lasts 1e\+06 s; at most 86400 s"),
    "time 1e300": ({"time": T + 1e300}, r"Trial\.time \(test\): .* within ±1e\+10 s"),
    "force 1e9 N": ({"force": np.full((5, 3), 1e9)}, r"Trial\.force \(test\): .* within ±10000 N"),
    "complex orientation": ({"orientation": np.ones((5, 4), complex)}, r"Trial\.orientation \(test\): expected real"),
}


@pytest.mark.parametrize("name", sorted(TRIALS))
def test_an_adl_trial_no_person_could_have_recorded_is_refused_by_field_and_row(name):
    changes, message = TRIALS[name]
    with pytest.raises(ValueError, match=message):
        _trial(**changes)


POSE_CSVS = {  # name: (rows, message)
    "time runs backwards": (
        "0.0,0,0,0,0,0,0,1\n0.2,0,0,0,0,0,0,1\n0.1,0,0,0,0,0,0,1\n",
        r"row 2: time 0\.1 runs backwards",
    ),
    "seven columns": ("0.0,0,0,0,0,0,1\n0.1,0,0,0,0,0,1\n", r"expected at least 2 rows of 8 columns"),
    "a word": ("0.0,0,0,zero,0,0,0,1\n0.1,0,0,0,0,0,0,1\n", r"pose file .*pose\.csv: "),
    "positions 1e300 m": ("0.0,1e300,0,0,0,0,0,1\n0.1,0,0,0,0,0,0,1\n", r"within ±1000 m"),
}


@pytest.mark.parametrize("name", sorted(POSE_CSVS))
def test_a_bad_pose_recording_is_refused_naming_the_file(tmp_path, name):
    rows, message = POSE_CSVS[name]
    path = tmp_path / "pose.csv"
    path.write_text(rows)
    with pytest.raises(ValueError, match=message):
        read_pose_csv(path, "pour")


@pytest.mark.timeout(20)
def test_a_fifo_among_the_recordings_is_refused_not_waited_on(tmp_path):
    (tmp_path / "reach").mkdir()
    os.mkfifo(tmp_path / "reach" / "trial_0001.csv")
    with pytest.raises(ValueError, match=r"trial_0001\.csv: expected a regular file, got a FIFO"):
        load_dim(tmp_path)
    os.mkfifo(tmp_path / "pose.csv")
    with pytest.raises(ValueError, match=r"pose file .*pose\.csv: expected a regular file, got a FIFO"):
        read_pose_csv(tmp_path / "pose.csv", "pour")


def _fields(n=8, state=3, action=3):
    rng = np.random.default_rng(0)
    return {
        "state": rng.normal(size=(n, state)),
        "action": rng.normal(size=(n, action)),
        "reward": rng.normal(size=(n, 2)),
        "next_state": rng.normal(size=(n, state)),
        "next_action": rng.normal(size=(n, action)),
        "done": np.zeros(n),
    }


def _npz(**changes) -> bytes:
    fields = _fields()
    fields.update(changes)
    fields = {k: v for k, v in fields.items() if v is not None}
    data = io.BytesIO()
    np.savez(data, **fields)
    return data.getvalue()


class _RunsCode:
    def __reduce__(self):
        return (os.system, ("true",))


TRANSITION_FILES = {  # name: (file bytes, message)
    "NaN reward": (_npz(reward=np.full((8, 2), np.nan)), r"Transitions\.reward: expected finite values"),
    "next_state of another width": (_npz(next_state=np.zeros((8, 5))), r"next_state: expected width 3 like state"),
    "rows differ": (_npz(action=np.zeros((7, 3))), r"Transitions\.action: expected 8 rows like state"),
    "done 0.5": (_npz(done=np.full(8, 0.5)), r"Transitions\.done: expected 0 or 1"),
    "missing field": (_npz(done=None), r"missing field\(s\) \['done'\]"),
    "truncated": (_npz()[:300], r"transitions .*t\.npz: "),
    "not a zip": (b"hello", r"transitions .*t\.npz: "),
    "strings": (_npz(state=np.full((8, 3), "x")), r"Transitions\.state: expected real numbers"),
    "a pickled object": (_npz(state=np.array([_RunsCode()], dtype=object)), r"allow_pickle=False"),
}


@pytest.mark.parametrize("name", sorted(TRANSITION_FILES))
def test_a_bad_transitions_file_is_refused_naming_the_file_and_field(tmp_path, name):
    data, message = TRANSITION_FILES[name]
    path = tmp_path / "t.npz"
    path.write_bytes(data)
    with pytest.raises(ValueError, match=message) as error:
        Transitions.load(path)
    assert str(path) in str(error.value)


def test_transitions_of_another_tasks_width_are_refused_and_good_ones_load(tmp_path):
    path = tmp_path / "t.npz"
    path.write_bytes(_npz())
    assert len(Transitions.load(path, state_dim=3, action_dim=3)) == 8
    with pytest.raises(ValueError, match=r"field 'state' has width 3, the task's state_dim is 9"):
        Transitions.load(path, state_dim=9)


@pytest.fixture(scope="module")
def checkpoint_payload(tmp_path_factory):
    from sf_policy.pretrain import PretrainConfig, pretrain
    from sf_policy.task_spec import ILLUSTRATIVE_SPECS

    spec = ILLUSTRATIVE_SPECS["psm"]
    path = tmp_path_factory.mktemp("ck") / "good.pt"
    fields = _fields(32)
    fields["reward"] = fields["reward"][:, 0]
    config = PretrainConfig(
        steps=4, batch_size=8, feature_dim=4, phi_hidden=(8,), psi_hidden=(8,), seed=0, reward_families=("reward",)
    )
    pretrain(
        {"reach": fields},
        config,
        out_path=path,
        representation={"kind": "test"},
        task_spec={k: getattr(spec, k) for k in spec.__dataclass_fields__},
    )
    return torch.load(path, weights_only=True)


def _wrong_shape(payload):
    key = next(k for k, v in payload["bank_state"].items() if torch.is_tensor(v) and v.ndim >= 1)
    payload["bank_state"][key] = torch.zeros(*(n + 1 for n in payload["bank_state"][key].shape))
    return key


def _missing_key(payload):
    key = next(iter(payload["bank_state"]))
    del payload["bank_state"][key]
    return key


@pytest.mark.parametrize("change", [_wrong_shape, _missing_key], ids=["wrong tensor shape", "missing key"])
def test_a_checkpoint_whose_tensors_do_not_fit_its_shape_is_refused_at_load(tmp_path, checkpoint_payload, change):
    payload = pickle.loads(pickle.dumps(checkpoint_payload))
    key = change(payload)
    payload["sha256"] = tensor_digest(payload)  # a consistent file, just not this module shape
    path = tmp_path / "bad.pt"
    torch.save(payload, path)
    with pytest.raises(ValueError, match=r"checkpoint .*bad\.pt: field 'bank_state' does not fit its 'shape'") as error:
        load_checkpoint(path)
    assert key.split(".")[0] in str(error.value) or "size mismatch" in str(error.value) or "Missing" in str(error.value)


@pytest.mark.timeout(20)
def test_a_fifo_as_checkpoint_is_refused_not_waited_on(tmp_path):
    os.mkfifo(tmp_path / "ck.pt")
    with pytest.raises(ValueError, match=r"checkpoint .*ck\.pt: expected a regular file, got a FIFO"):
        load_checkpoint(tmp_path / "ck.pt")


NUMBERS = {  # name: (value, message)
    "strings": (["0.1", "0.2", "0.3"], r"action: expected real numbers, got strings"),
    "booleans": ([True, False, True], r"action: expected real numbers, got booleans"),
    "complex": ([1j, 0.0, 0.0], r"action: expected real numbers, got complex numbers"),
    "objects": ([None, 0.0, 0.0], r"action: expected real numbers, got objects"),
    "ragged": ([[0.1], [0.2, 0.3]], r"action: expected numbers"),
    "NaN": ([np.nan, 0.0, 0.0], r"action: expected finite values"),
    "wrong shape": ([0.1, 0.2], r"action: expected shape \(3,\)"),
}


@pytest.mark.parametrize("name", sorted(NUMBERS))
def test_numbers_given_as_anything_but_real_numbers_are_refused(name):
    value, message = NUMBERS[name]
    with pytest.raises(ValueError, match=message):
        finite_array("action", value, (3,))
