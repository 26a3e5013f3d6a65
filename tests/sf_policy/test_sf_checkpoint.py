"""Checkpoints: round trip, atomic write, resume after an interruption, refusal on mismatch."""

import os

import numpy as np
import pytest
import torch

import sf_policy.pretrain as pretrain_module
from sf_policy.checkpoint import load_checkpoint, save_checkpoint
from sf_policy.pretrain import PretrainConfig, pretrain
from sf_policy.task_spec import ILLUSTRATIVE_SPECS

SPEC = ILLUSTRATIVE_SPECS["psm"]

SPEC_DICT = {k: getattr(SPEC, k) for k in SPEC.__dataclass_fields__}
REPRESENTATION = {"kind": "test", "scale": 0.03, "matrix": np.eye(2)}


def _transitions(seed):
    rng = np.random.default_rng(seed)
    s = rng.normal(size=(64, 3)).astype(np.float32)
    a = (-0.1 * s).astype(np.float32)
    return {
        "state": s,
        "action": a,
        "reward": -np.linalg.norm(s + a, axis=1),
        "next_state": s + a,
        "next_action": a * 0.9,
        "done": np.zeros(64, np.float32),
    }


MODULES = {"reach": _transitions(0), "slow": _transitions(1)}


def _config(**overrides):
    values = dict(
        steps=40,
        batch_size=16,
        feature_dim=4,
        phi_hidden=(16, 16),
        psi_hidden=(16, 16, 16),
        checkpoint_every=10,
        log_every=5,
        seed=2,
        reward_families=("reward",),
    )
    values.update(overrides)
    return PretrainConfig(**values)


def _run(path, **kwargs):
    return pretrain(
        MODULES,
        _config(**kwargs.pop("config", {})),
        out_path=path,
        representation=REPRESENTATION,
        task_spec=SPEC_DICT,
        **kwargs,
    )


def test_round_trip_keeps_weights_and_metadata(tmp_path):
    path = tmp_path / "modules.pt"
    result = _run(path)
    checkpoint = load_checkpoint(path)
    assert checkpoint.activities == ["reach", "slow"] and checkpoint.step == 40 and checkpoint.complete
    assert (checkpoint.shape.state_dim, checkpoint.shape.action_dim, checkpoint.shape.feature_dim) == (3, 3, 4)
    assert checkpoint.embodiment == "psm" and checkpoint.make_task_spec() == SPEC
    assert checkpoint.config["batch_size"] == 16 and checkpoint.versions["torch"] == torch.__version__
    from sf_policy.checkpoint import from_plain

    restored = from_plain(checkpoint.representation)
    np.testing.assert_array_equal(restored["matrix"], np.eye(2))
    bank = checkpoint.bank()
    for (name, a), b in zip(result.bank.state_dict().items(), bank.state_dict().values()):
        torch.testing.assert_close(a, b, msg=name)
    assert len(checkpoint.history) == 8


def test_resume_after_interruption_gives_the_uninterrupted_result(tmp_path):
    straight = _run(tmp_path / "straight.pt")
    path = tmp_path / "interrupted.pt"
    partial = _run(path, stop_after=20)
    assert partial.step == 20 and not load_checkpoint(path).complete
    resumed = _run(path, resume=True)
    assert resumed.resumed_from == 20 and resumed.step == 40
    for (name, a), b in zip(straight.bank.state_dict().items(), resumed.bank.state_dict().values()):
        torch.testing.assert_close(a, b, msg=name)
    assert load_checkpoint(path).complete


def test_keyboard_interrupt_saves_the_last_step(tmp_path, monkeypatch):
    path = tmp_path / "ctrl_c.pt"
    calls = {"n": 0}
    original = pretrain_module._polyak

    def polyak_then_interrupt(*args):
        original(*args)
        calls["n"] += 1
        if calls["n"] == 13:
            raise KeyboardInterrupt

    monkeypatch.setattr(pretrain_module, "_polyak", polyak_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        _run(path)
    assert load_checkpoint(path).step == 12  # step 13's counter had not advanced when it was interrupted


def test_write_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "modules.pt"
    _run(path, config={"steps": 10})
    before = path.read_bytes()

    def broken_save(obj, stream):
        stream.write(b"half a checkpoint")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(load_checkpoint(path), path)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["modules.pt"]


def test_mismatch_is_refused_naming_the_field_and_both_values(tmp_path):
    path = tmp_path / "modules.pt"
    _run(path, config={"steps": 10})
    with pytest.raises(ValueError, match=r"'state_dim' is 3 in the checkpoint but 6"):
        load_checkpoint(path, expected={"state_dim": 6})
    with pytest.raises(ValueError, match=r"'embodiment' is 'psm' in the checkpoint but 'ecm'"):
        load_checkpoint(path, expected={"embodiment": "ecm"})
    with pytest.raises(ValueError, match=r"'config.learning_rate' is 0.0003 in the checkpoint but 0.001"):
        _run(path, resume=True, config={"learning_rate": 1e-3})
    with pytest.raises(ValueError, match="activities"):
        pretrain({"reach": MODULES["reach"]}, _config(), out_path=path, resume=True)
    with pytest.raises(ValueError, match="no such file"):
        load_checkpoint(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "junk.pt")


def test_resume_refuses_a_different_representation(tmp_path):
    path = tmp_path / "modules.pt"
    _run(path, stop_after=10)
    other = dict(REPRESENTATION, scale=0.05)
    with pytest.raises(ValueError, match="'representation' differs"):
        pretrain(MODULES, _config(), out_path=path, resume=True, representation=other, task_spec=SPEC_DICT)


def _rewrite(path, change):
    """Rewrite the raw checkpoint file with ``change(payload)`` applied, keeping its stored checksum."""
    payload = torch.load(path, map_location="cpu", weights_only=True)
    change(payload)
    torch.save(payload, path)


def test_a_corrupted_tensor_or_nan_state_is_refused_naming_file_and_tensor(tmp_path):
    path = tmp_path / "modules.pt"
    _run(path, config={"steps": 10})
    name = next(iter(load_checkpoint(path).bank_state))

    def flip(payload):
        payload["bank_state"][name].view(-1)[0] += 1.0

    _rewrite(path, flip)
    with pytest.raises(ValueError, match=rf"{path}.*sha256.*corrupted"):
        load_checkpoint(path)
    _run(path, config={"steps": 10})

    def poison_optimiser(payload):  # then re-stamp the checksum: only the NaN check can catch it
        for value in payload["training"]["optimizer"]["state"].values():
            for tensor in value.values():
                if tensor.is_floating_point() and tensor.numel() > 1:
                    tensor.view(-1)[0] = float("nan")
        from sf_policy.checkpoint import tensor_digest

        payload["sha256"] = tensor_digest(payload)

    _rewrite(path, poison_optimiser)
    with pytest.raises(ValueError, match=rf"{path}.*training\.optimizer.*NaN"):
        load_checkpoint(path)
    with pytest.raises(ValueError, match="NaN"):  # a NaN resume is refused, not continued
        _run(path, config={"steps": 20}, resume=True)


def test_saving_refuses_non_finite_weights(tmp_path):
    path = tmp_path / "modules.pt"
    _run(path, config={"steps": 10})
    checkpoint = load_checkpoint(path)
    name = next(iter(checkpoint.bank_state))
    checkpoint.bank_state[name].view(-1)[0] = float("inf")
    with pytest.raises(ValueError, match=rf"bank_state\.{name}.*infinite"):
        save_checkpoint(checkpoint, tmp_path / "bad.pt")
    assert not (tmp_path / "bad.pt").exists()


def test_missing_field_incomplete_and_stale_temporary_files(tmp_path):
    path = tmp_path / "modules.pt"
    _run(path, config={"steps": 10})
    checkpoint = load_checkpoint(path)
    checkpoint.complete = False
    stale = tmp_path / "modules.pt.abc123.tmp"
    stale.write_bytes(b"left by a SIGKILL")
    save_checkpoint(checkpoint, path)
    assert sorted(os.listdir(tmp_path)) == ["modules.pt"], "the next write removes the stale temporary file"
    with pytest.warns(UserWarning, match="incomplete"):
        load_checkpoint(path)
    _rewrite(path, lambda payload: payload.pop("shape"))
    with pytest.raises(ValueError, match=rf"{path}: missing field 'shape'"):
        load_checkpoint(path)
