"""Checkpoints of pretrained skill modules.

A checkpoint is one `torch.save` file holding only tensors and plain Python values (so it loads
with `weights_only=True`, never unpickling code): the bank's weights, the target ψ weights and
optimiser state (for resuming), the representation's fitted parameters (`Representation.to_dict()`),
activity names, dimensions, the TaskSpec it was trained for, the training config, the step
counter, random-generator states and versions. Files are written atomically: a temporary file in
the same folder, then `os.replace`, so an interruption never leaves a half-written checkpoint (and the
next write removes temporary files an interruption left behind).

Integrity: every tensor must be finite to be saved, and the file stores a SHA-256 of all its tensors
(names, dtypes, shapes, bytes); loading recomputes it and checks finiteness again, so a corrupted or
NaN checkpoint is refused (never resumed from) with an error naming the file and the tensor.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import os
import platform
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from sf_policy.networks import ModuleBank, ModuleShape
from sf_policy.validation import read_data_file

FORMAT = "dvrk-sf/sf-modules"
FORMAT_VERSION = 1
# Fields every checkpoint file has; the others are optional.
REQUIRED_FIELDS = ("format", "format_version", "shape", "activities", "bank_state")


def _tensors(value, name: str):
    """(dotted name, tensor) for every tensor inside nested dicts/lists, in a stable order."""
    if isinstance(value, torch.Tensor):
        yield name, value
    elif isinstance(value, dict):
        for key in sorted(value, key=str):
            yield from _tensors(value[key], f"{name}.{key}")
    elif isinstance(value, (list, tuple)):
        for index, item in enumerate(value):
            yield from _tensors(item, f"{name}[{index}]")


def tensor_digest(payload: dict) -> str:
    """SHA-256 of the weights and training state: each tensor's name, dtype, shape and bytes."""
    digest = hashlib.sha256()
    for name, tensor in _tensors({"bank_state": payload.get("bank_state"), "training": payload.get("training")}, ""):
        data = tensor.detach().cpu().contiguous().reshape(-1)
        digest.update(f"{name}|{data.dtype}|{tuple(tensor.shape)}|".encode())
        digest.update(data.view(torch.uint8).numpy().tobytes() if data.numel() else b"")
    return digest.hexdigest()


def _check_finite(payload: dict, where: str) -> None:
    for name, tensor in _tensors({"bank_state": payload.get("bank_state"), "training": payload.get("training")}, ""):
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise ValueError(
                f"{where}: tensor '{name.lstrip('.')}' holds NaN or infinite values "
                f"({int((~torch.isfinite(tensor)).sum())} of {tensor.numel()})"
            )


def package_version() -> str:
    try:
        from importlib.metadata import version

        return version("dvrk-sf")
    except Exception:  # not installed (running from the source tree)
        return "0.1.0+source"


def versions() -> dict:
    return {
        "package": package_version(),
        "torch": str(torch.__version__),
        "numpy": str(np.__version__),
        "python": platform.python_version(),
    }


def to_plain(value):
    """Numpy arrays/scalars and tuples → lists/floats, recursively (weights_only-safe values)."""
    if isinstance(value, np.ndarray):
        return {"__ndarray__": value.tolist(), "dtype": str(value.dtype)}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {str(k): to_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_plain(v) for v in value]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return to_plain(dataclasses.asdict(value))
    return value


def from_plain(value):
    """Inverse of `to_plain` for arrays (lists stay lists)."""
    if isinstance(value, dict):
        if set(value) == {"__ndarray__", "dtype"}:
            return np.asarray(value["__ndarray__"], dtype=value["dtype"])
        return {k: from_plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [from_plain(v) for v in value]
    return value


@dataclass
class Checkpoint:
    shape: ModuleShape
    activities: list
    bank_state: dict
    representation: dict | None = None
    task_spec: dict | None = None
    config: dict = field(default_factory=dict)
    step: int = 0
    complete: bool = True
    training: dict | None = None  # target ψ, optimiser and RNG states (for resuming)
    history: list = field(default_factory=list)
    versions: dict = field(default_factory=versions)
    path: str | None = None

    @property
    def embodiment(self) -> str | None:
        return None if self.task_spec is None else self.task_spec.get("embodiment")

    def bank(self) -> ModuleBank:
        bank = ModuleBank(self.shape, self.activities)
        bank.load_state_dict(self.bank_state)
        bank.eval()
        return bank

    def make_representation(self):
        """The fitted representation (`sf_policy.adl.Representation.from_dict`)."""
        if self.representation is None:
            raise ValueError(f"checkpoint {self.path}: holds no representation parameters")
        from sf_policy.adl import Representation  # imported here: adl is optional for loading weights

        return Representation.from_dict(from_plain(self.representation))

    def make_task_spec(self):
        if self.task_spec is None:
            raise ValueError(f"checkpoint {self.path}: holds no TaskSpec")
        from sf_policy.task_spec import TaskSpec

        data = dict(self.task_spec)
        for key in ("action_low", "action_high", "observation_offset", "image_jacobian"):
            if isinstance(data.get(key), list):
                data[key] = tuple(data[key])
        return TaskSpec(**data)

    def describe(self) -> dict:
        """The fields that must match between a checkpoint and the configuration loading it."""
        spec = self.task_spec or {}
        return {
            "activities": list(self.activities),
            "state_dim": self.shape.state_dim,
            "action_dim": self.shape.action_dim,
            "feature_dim": self.shape.feature_dim,
            "phi_hidden": list(self.shape.phi_hidden),
            "psi_hidden": list(self.shape.psi_hidden),
            "embodiment": spec.get("embodiment"),
            "observation_dim": spec.get("observation_dim"),
            "task_action_dim": spec.get("action_dim"),
            "history": spec.get("history"),
        }


def check_matches(checkpoint: Checkpoint, expected: dict, what: str = "the requested configuration") -> None:
    """Raise ValueError naming the first field whose value differs (keys missing in `expected` are skipped)."""
    have = checkpoint.describe()
    have.update({f"config.{k}": v for k, v in checkpoint.config.items()})
    for key, want in expected.items():
        if key not in have:
            raise ValueError(f"check_matches: unknown field {key!r}; known fields: {sorted(have)}")
        got = have[key]
        if to_plain(got) != to_plain(want):
            raise ValueError(
                f"checkpoint {checkpoint.path}: field {key!r} is {got!r} in the checkpoint but {want!r} in {what}"
            )


def save_checkpoint(checkpoint: Checkpoint, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "shape": checkpoint.shape.to_dict(),
        "activities": list(checkpoint.activities),
        "bank_state": {k: v.detach().cpu().clone() for k, v in checkpoint.bank_state.items()},
        "representation": to_plain(checkpoint.representation),
        "task_spec": to_plain(checkpoint.task_spec),
        "config": to_plain(checkpoint.config),
        "step": int(checkpoint.step),
        "complete": bool(checkpoint.complete),
        "training": checkpoint.training,
        "history": to_plain(checkpoint.history),
        "versions": {str(k): str(v) for k, v in checkpoint.versions.items()},
    }
    _check_finite(payload, f"save_checkpoint {path}")
    payload["sha256"] = tensor_digest(payload)
    return write_torch_atomic(payload, path)


def write_torch_atomic(payload: dict, path) -> Path:
    """`torch.save(payload)` to `path` atomically: a synced temporary file in the same folder, then `os.replace`
    (temporary files an interrupted write left behind are removed first)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    for stale in path.parent.glob(f"{path.name}.*.tmp"):  # left by an interrupted write
        stale.unlink(missing_ok=True)
    handle, tmp_name = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(handle, "wb") as stream:
            torch.save(payload, stream)
            stream.flush()
            os.fsync(stream.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_name, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual permissions
        os.replace(tmp_name, path)
    except BaseException:
        if os.path.exists(tmp_name):
            os.unlink(tmp_name)
        raise
    return path


def read_torch_payload(path: Path, kind: str, file_format: str, version: int, fields) -> dict:
    """The tensors-only torch file at `path` (a regular, bounded file: never a FIFO or a device), checked for
    its 'format', 'format_version' and `fields`; ValueError names the file (as a `kind`) and the field."""
    data = read_data_file(path, kind)
    try:
        payload = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as error:
        raise ValueError(f"{kind} {path}: not a readable {kind} file ({error})") from error
    if not isinstance(payload, dict) or payload.get("format") != file_format:
        got = payload.get("format") if isinstance(payload, dict) else None
        raise ValueError(f"{kind} {path}: field 'format' is {got!r}, expected {file_format!r}")
    if payload.get("format_version") != version:
        raise ValueError(
            f"{kind} {path}: field 'format_version' is {payload.get('format_version')!r}, this build reads {version}"
        )
    missing = [key for key in fields if key not in payload]
    if missing:
        raise ValueError(f"{kind} {path}: missing field {missing[0]!r} (a {kind} file has {list(fields)})")
    return payload


def load_checkpoint(path, expected: dict | None = None) -> Checkpoint:
    path = Path(path)
    if not path.exists():
        raise ValueError(f"checkpoint: no such file {path}")
    payload = read_torch_payload(path, "checkpoint", FORMAT, FORMAT_VERSION, REQUIRED_FIELDS)
    if "sha256" not in payload:
        warnings.warn(
            f"checkpoint {path}: written without a tensor checksum; its integrity cannot be checked", stacklevel=2
        )
    elif tensor_digest(payload) != payload["sha256"]:
        raise ValueError(f"checkpoint {path}: the tensors do not match the stored sha256 (the file is corrupted)")
    _check_finite(payload, f"checkpoint {path}")
    try:
        shape = ModuleShape.from_dict(payload["shape"])
    except (KeyError, TypeError, ValueError) as error:
        raise ValueError(
            f"checkpoint {path}: field 'shape' is not a module shape ({type(error).__name__}: {error})"
        ) from None
    checkpoint = Checkpoint(
        shape=shape,
        activities=list(payload["activities"]),
        bank_state=payload["bank_state"],
        representation=payload.get("representation"),
        task_spec=payload.get("task_spec"),
        config=payload.get("config") or {},
        step=int(payload.get("step", 0)),
        complete=bool(payload.get("complete", True)),
        training=payload.get("training"),
        history=payload.get("history") or [],
        versions=payload.get("versions") or {},
        path=str(path),
    )
    try:  # the tensors fit the declared shape: wrong sizes or missing keys are named here, not deep in adapt
        checkpoint.bank()
    except (RuntimeError, KeyError, TypeError, ValueError) as error:
        first = (str(error).strip().splitlines() or [type(error).__name__])[0]
        detail = "; ".join(line.strip() for line in str(error).strip().splitlines()[1:3])
        raise ValueError(
            f"checkpoint {path}: field 'bank_state' does not fit its 'shape' ({first}{': ' + detail if detail else ''})"
        ) from None
    if not checkpoint.complete:
        warnings.warn(
            f"checkpoint {path}: marked incomplete (training stopped at step {checkpoint.step}); "
            "resume it to finish, or use it knowing it is partly trained",
            stacklevel=2,
        )
    if expected:
        check_matches(checkpoint, expected)
    return checkpoint
