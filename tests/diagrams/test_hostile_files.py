"""Files that can hold code are never run: a saved learner run is read with torch's weights_only loader and
its SB3 pickles only under this user's signature; an SB3 policy zip is loaded only when signed. Each hostile
file below is refused with a message naming it, and the code it holds never runs."""

from __future__ import annotations

import base64
import io
import json
import os
import pathlib
import pickle
import zipfile
from dataclasses import replace

import pytest

from diagrams.tasks import default_config

pytest.importorskip("stable_baselines3", reason="the optional extra sb3 (pip install 'dvrk-sf[sb3]')")

import torch  # noqa: E402

from diagrams.learners.sb3_runner import PROGRESS_FORMAT, evaluate_sb3_policy, run_sb3_sac  # noqa: E402
from diagrams.signatures import UntrustedFile, signature_path, write_signature  # noqa: E402

SMALL = {"batch_size": 16, "learning_starts": 20, "buffer_size": 5000, "policy_kwargs": {"net_arch": [16, 16]}}


class RunsCode:
    """Unpickling this touches `marker`: what a crafted file would do instead."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (pathlib.Path.touch, (pathlib.Path(self.marker),))


class Interrupted(Exception):
    pass


def _stop(record):  # the state after episode 0 is saved before episode 1 steps
    if record.episode == 1:
        raise Interrupted


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    folder = tmp_path_factory.mktemp("saved")
    config = replace(default_config("psm-reach"), max_episode_steps=25)
    run = dict(seed=0, task_config=config, overrides=SMALL)
    with pytest.raises(Interrupted):
        run_sb3_sac("psm-reach", 2, progress_path=folder / "progress.pt", progress_every=1, on_episode=_stop, **run)
    run_sb3_sac("psm-reach", 1, policy_path=folder / "policy.zip", **run)
    return folder, run


def _progress(path, run, marker):
    """Resume the saved run at `path`; the marker must not appear whatever happens."""
    try:
        return run_sb3_sac("psm-reach", 2, progress_path=path, progress_every=1, **run)
    finally:
        assert not marker.exists(), "a file's code ran"


def _pickled_state(marker) -> bytes:
    data = io.BytesIO()
    torch.save({"format": PROGRESS_FORMAT, "state": RunsCode(marker)}, data)
    return data.getvalue()


def _old_format(marker) -> bytes:  # what format 1 files were: a plain pickle read with weights_only=False
    return pickle.dumps({"format": 1, "run": {}, "model": RunsCode(marker)}, protocol=2)


def _resigned_elsewhere(saved_bytes: bytes) -> bytes:
    outer = torch.load(io.BytesIO(saved_bytes), weights_only=True)
    outer["signature"] = "0" * 64
    data = io.BytesIO()
    torch.save(outer, data)
    return data.getvalue()


def _tampered(saved_bytes: bytes) -> bytes:
    outer = torch.load(io.BytesIO(saved_bytes), weights_only=True)
    state = torch.load(io.BytesIO(outer["state"]), weights_only=True)
    state["records"] = []
    inner, data = io.BytesIO(), io.BytesIO()
    torch.save(state, inner)
    torch.save({**outer, "state": inner.getvalue()}, data)
    return data.getvalue()


PROGRESS_FILES = {
    "pickle-with-code": (lambda marker, good: _pickled_state(marker), r"not a saved learner run of this version"),
    "old-format-pickle": (lambda marker, good: _old_format(marker), r"not a saved learner run of this version"),
    "truncated": (lambda marker, good: good[: len(good) // 2], r"not a saved learner run"),
    "empty": (lambda marker, good: b"", r"not a saved learner run"),
    "signature-of-another-key": (lambda marker, good: _resigned_elsewhere(good), r"signature does not match"),
    "state-changed-after-signing": (lambda marker, good: _tampered(good), r"signature does not match"),
}


@pytest.mark.parametrize("name", sorted(PROGRESS_FILES))
def test_a_hostile_saved_learner_run_is_refused_and_runs_nothing(saved, tmp_path, name):
    folder, run = saved
    make, message = PROGRESS_FILES[name]
    marker = tmp_path / "ran"
    path = tmp_path / "progress.pt"
    path.write_bytes(make(marker, (folder / "progress.pt").read_bytes()))
    with pytest.raises(ValueError, match=rf"progress\.pt: .*{message}"):
        _progress(path, run, marker)


def test_a_saved_learner_run_without_a_key_on_this_machine_is_refused(saved, tmp_path, monkeypatch):
    folder, run = saved
    monkeypatch.setenv("DVRK_SF_KEY_FILE", str(tmp_path / "no-key"))
    with pytest.raises(UntrustedFile, match=r"no signing key on this machine .*`dvrk-sf trust "):
        _progress(folder / "progress.pt", run, tmp_path / "ran")


def test_a_fifo_as_saved_learner_run_is_refused_not_waited_on(saved, tmp_path):
    _, run = saved
    os.mkfifo(tmp_path / "progress.pt")
    with pytest.raises(ValueError, match=r"progress\.pt: expected a regular file, got a FIFO"):
        _progress(tmp_path / "progress.pt", run, tmp_path / "ran")


def _zip_with_code(marker) -> bytes:
    space = {":type:": "<class 'gymnasium.spaces.box.Box'>", ":serialized:": ""}
    space[":serialized:"] = base64.b64encode(pickle.dumps(RunsCode(marker))).decode()
    data = io.BytesIO()
    with zipfile.ZipFile(data, "w") as archive:
        archive.writestr("data", json.dumps({"observation_space": space, "action_space": space}))
    return data.getvalue()


def _evaluate(path, marker):
    try:
        return evaluate_sb3_policy(path, "psm-reach", 1)
    finally:
        assert not marker.exists(), "a file's code ran"


POLICY_FILES = {  # name: (zip bytes, signature beside it: None, 'own' or 'copied', expected message)
    "cloudpickle-with-code-unsigned": (_zip_with_code, None, r"refused: .* no signature is beside it"),
    "cloudpickle-with-code-foreign-signature": (_zip_with_code, "copied", r"refused: .* signature does not match"),
    "real-policy-changed-after-signing": (
        lambda m: b"PK" + b"\0" * 64,
        "copied",
        r"refused: .* signature does not match",
    ),
    "real-policy-without-its-signature": (None, None, r"refused: .* no signature is beside it"),
}


@pytest.mark.parametrize("name", sorted(POLICY_FILES))
def test_a_hostile_policy_zip_is_refused_and_runs_nothing(saved, tmp_path, name):
    folder, _ = saved
    make, signature, message = POLICY_FILES[name]
    marker, path = tmp_path / "ran", tmp_path / "policy.zip"
    path.write_bytes((folder / "policy.zip").read_bytes() if make is None else make(marker))
    if signature == "copied":  # the signature of the project's own policy, beside another file
        signature_path(path).write_bytes(signature_path(folder / "policy.zip").read_bytes())
    with pytest.raises(UntrustedFile, match=rf"policy\.zip: {message}.* `dvrk-sf trust .*policy\.zip`"):
        _evaluate(path, marker)


def test_the_projects_own_policy_loads_and_a_vouched_for_copy_loads_after_dvrk_sf_trust(saved, tmp_path, capsys):
    from diagrams.cli import main

    folder, _ = saved
    assert evaluate_sb3_policy(folder / "policy.zip", "psm-reach", 1)["episodes"] == 1
    copy = tmp_path / "copied.zip"
    copy.write_bytes((folder / "policy.zip").read_bytes())
    assert main(["evaluate", "--policy", str(copy), "--task", "psm-reach", "--episodes", "1"]) == 2
    assert "no signature is beside it" in capsys.readouterr().out
    assert main(["trust", str(copy)]) == 0
    assert main(["evaluate", "--policy", str(copy), "--task", "psm-reach", "--episodes", "1"]) == 0


def test_dvrk_sf_trust_re_signs_a_saved_learner_run_it_vouches_for(saved, tmp_path):
    from diagrams.cli import main

    folder, run = saved
    path = tmp_path / "progress.pt"
    path.write_bytes(_resigned_elsewhere((folder / "progress.pt").read_bytes()))
    with pytest.raises(UntrustedFile):
        _progress(path, run, tmp_path / "ran")
    assert main(["trust", str(path)]) == 0
    assert len(_progress(path, run, tmp_path / "ran")) == 2


def test_a_signing_key_others_can_read_is_refused(saved, tmp_path, monkeypatch):
    folder, _ = saved
    key = tmp_path / "key"
    key.write_bytes(os.urandom(32))
    key.chmod(0o644)
    monkeypatch.setenv("DVRK_SF_KEY_FILE", str(key))
    with pytest.raises(ValueError, match=r"signing key .*key: readable or writable by others \(mode 644\)"):
        write_signature(tmp_path / "x.zip", b"data")
