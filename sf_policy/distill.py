"""A distilled ψ: a small student MLP per module trained to reproduce the pretrained ψ_k, for fast GPI screening.

Why: on a CPU without bfloat16 matrix units (this project's AVX2 AMD EPYC VM) one GPI decision over the full ψ
(Table 3: three hidden layers of 256) at K=3 modules and N=256 candidates is ≈200 MFLOP of float32 GEMMs,
≥6 ms at the machine's measured single-thread peak (docs/speed-gpi.md). A student ψ̂_k with hidden layers
`DistillConfig.hidden` (default one layer of 128, ≈250x fewer multiply-adds per candidate) computes Q̂_k = ψ̂_kᵀ w_k for
all candidates in a fraction of that; `sf_policy.gpi.GPISelector` uses it with precision 'student' (its
values alone) or 'distilled' (it screens, the full ψ re-scores the `rescore` best in float32).

The student regresses the vector ψ_k(s, a) ∈ R^d itself, not ψ_kᵀ w for one w: w_Surg is regressed online, so
the student must serve any w. Training data (`distill`): states from the pretraining transitions (half as they
are, half jittered by `state_noise` × the per-dimension std), actions drawn as GPI draws candidates (a share
`local_fraction` around the transitions' own actions, the rest uniform over the task's action bound, mapped
into Z), `actions_per_state` at each state, labelled once by the teacher; loss: the mean squared error of ψ
normalised per (module, dimension) plus that of its deviation from the mean over the actions at the same state,
normalised by that deviation's own spread (GPI ranks actions at one state: that part must not drown in the
states' variation); the normalisation is folded back into the last layer afterwards. Fixed settings, chosen
before any comparison.

Files: `save_student` writes one `torch.save` dict of tensors and plain values (loads with `weights_only=True`),
atomically (temporary file, then `os.replace`), with a SHA-256 of its tensors and a fingerprint of the teacher's
ψ weights; `load_student(path, bank)` refuses a corrupted file, a NaN, or a student of other modules, naming
the file and the field. The conventional place is beside the checkpoint: `student_path(checkpoint)`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from sf_policy.checkpoint import read_torch_payload, write_torch_atomic
from sf_policy.networks import ModuleShape, StackedMLP

STUDENT_FORMAT = "dvrk-sf/psi-student"
STUDENT_FORMAT_VERSION = 1
STUDENT_SUFFIX = ".student.pt"
STUDENT_FIELDS = ("format", "format_version", "shape", "activities", "teacher_psi_sha256", "student_state", "sha256")


@dataclass(frozen=True)
class DistillConfig:
    # The student's hidden layers (the teacher's ψ: (256, 256, 256)): one of 128 met the 0.5 ms decision on this
    # project's AVX2 VM where (64, 32) took 0.55 ms, with near-equal held-out quality (docs/speed-gpi.md).
    hidden: tuple = (128,)
    samples: int = 65_536  # (s, a) pairs labelled by the teacher
    actions_per_state: int = 32  # ... in groups of this many actions at one state (the loss weighs their spread)
    steps: int = 4_000
    batch_size: int = 512
    learning_rate: float = 3e-3  # Adam, cosine-decayed to 0 over `steps`
    state_noise: float = 0.25  # jitter of half the states, in units of the data's per-dimension std
    local_fraction: float = 0.25  # share of actions drawn around the transitions' actions (as GPIConfig)
    local_std: float = 0.2  # their std, as a fraction of the half-range of the action bound in Z
    held_out: float = 0.1  # share of states kept out of training for the report
    seed: int = 0

    def __post_init__(self):
        hidden = tuple(self.hidden)
        if not hidden or any(not isinstance(h, int) or h <= 0 for h in hidden):
            raise ValueError(f"DistillConfig.hidden: expected positive layer sizes, got {self.hidden!r}")
        object.__setattr__(self, "hidden", hidden)
        for name in ("samples", "actions_per_state", "steps", "batch_size"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value > 0):
                raise ValueError(f"DistillConfig.{name}: expected a positive integer, got {value!r}")
        for name in ("learning_rate", "local_std"):
            if not getattr(self, name) > 0:
                raise ValueError(f"DistillConfig.{name}: expected a positive number, got {getattr(self, name)!r}")
        for name in ("state_noise", "local_fraction"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"DistillConfig.{name}: expected a value in [0, 1], got {getattr(self, name)!r}")
        if not 0 < self.held_out < 0.5:
            raise ValueError(f"DistillConfig.held_out: expected a value in (0, 0.5), got {self.held_out!r}")

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}


class PsiStudent(nn.Module):
    """K student ψ̂_k (`StackedMLP`), with the teacher's module names and dimensions. Duck-types the parts of a
    `ModuleBank` that value passes read: `shape` (its `psi_hidden` the student's), `names`, `count`, `psi_net`."""

    def __init__(self, shape: ModuleShape, names, teacher_psi_sha256: str, seed: int = 0):
        super().__init__()
        self.shape = shape
        self.names = [str(n) for n in names]
        self.teacher_psi_sha256 = str(teacher_psi_sha256)
        generator = torch.Generator().manual_seed(int(seed))
        self.psi_net = StackedMLP(
            len(self.names), shape.state_dim + shape.action_dim, shape.psi_hidden, shape.feature_dim, generator
        )

    @property
    def count(self) -> int:
        return len(self.names)

    def psi(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.psi_net(torch.cat([states, actions], dim=-1))

    def multiply_adds_per_candidate(self) -> int:
        """Per module and candidate, with the first layer's state part computed once per decision and the last
        layer folded into w (as `StudentValuePass` runs it)."""
        sizes = [self.shape.action_dim, *self.shape.psi_hidden]
        return sum(a * b for a, b in zip(sizes[:-1], sizes[1:])) + self.shape.psi_hidden[-1]


def psi_fingerprint(bank) -> str:
    """SHA-256 of a bank's ψ weights (names, dtypes, shapes, bytes): which teacher a student belongs to."""
    digest = hashlib.sha256()
    for name, tensor in sorted(bank.psi_net.state_dict().items()):
        data = tensor.detach().cpu().contiguous().reshape(-1)
        digest.update(f"{name}|{data.dtype}|{tuple(tensor.shape)}|".encode())
        digest.update(data.view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


class StudentValuePass:
    """Q̂_k(s, a_n) = ψ̂_k(s, a_n)ᵀ w_k for one state and N candidates: the student's first layer split into a state
    part (once per decision, numpy) and an action part, its last layer folded into w (numpy), the layers between as
    batched GEMMs over modules (torch/MKL) into buffers kept per N (allocating them costs more than the GEMMs at
    these sizes), ReLU in place, no autograd. Equal to `reference_values` up to float32 rounding order. Not
    thread-safe (buffers)."""

    def __init__(self, student: PsiStudent):
        with torch.no_grad():
            weights = [w.detach().float().clone() for w in student.psi_net.weights]
            biases = [b.detach().float().clone() for b in student.psi_net.biases]
        ds = student.shape.state_dim
        self.count = student.count
        self.state_dim, self.action_dim = ds, student.shape.action_dim
        self.first_state = weights[0][:, :ds, :].numpy().copy()  # (K, ds, H1)
        self.first_bias = biases[0].numpy().copy()  # (K, 1, H1)
        self.first_action = weights[0][:, ds:, :].contiguous()  # (K, da, H1)
        self.hidden = list(zip(weights[1:-1], biases[1:-1]))
        self.last_weight = weights[-1].numpy().copy()  # (K, H, d)
        self.last_bias = biases[-1][:, 0, :].numpy().copy()  # (K, d)
        self._buffers = {}

    def _buffers_for(self, n: int) -> tuple:
        entry = self._buffers.get(n)
        if entry is None:
            if len(self._buffers) >= 4:  # a few candidate counts; memory stays bounded
                self._buffers.pop(next(iter(self._buffers)))
            widths = [self.first_action.shape[2]] + [w.shape[2] for w, _ in self.hidden]
            outputs = [torch.empty(self.count, n, width) for width in widths]
            state_part = torch.empty(self.count, 1, widths[0])
            biases = [state_part.expand(-1, n, -1)] + [b.expand(-1, n, -1) for _, b in self.hidden]
            entry = self._buffers[n] = (state_part, state_part.numpy(), outputs, biases, outputs[-1].numpy())
        return entry

    def values(self, state: np.ndarray, candidates: torch.Tensor, weights: np.ndarray) -> np.ndarray:
        """state (ds,), candidates (N, da) float32 tensor, weights (K, d) → Q̂ (K, N) float32 numpy, a fresh array."""
        weights = np.asarray(weights, dtype=np.float32)
        if weights.shape != self.last_bias.shape:
            raise ValueError(f"weights: expected shape {self.last_bias.shape}, got {weights.shape}")
        if candidates.dim() != 2 or candidates.shape[1] != self.action_dim:
            raise ValueError(f"candidates: expected (N, {self.action_dim}), got {tuple(candidates.shape)}")
        state = np.asarray(state, dtype=np.float32).reshape(-1)
        if state.shape != (self.state_dim,):
            raise ValueError(f"state: expected shape ({self.state_dim},), got {state.shape}")
        state_part, state_array, outputs, biases, last = self._buffers_for(candidates.shape[0])
        np.matmul(state, self.first_state, out=state_array[:, 0, :])  # (K, H1): W_s s per module
        state_array += self.first_bias
        folded = np.matmul(self.last_weight, weights[:, :, None])  # (K, H, 1)
        constant = np.einsum("kd,kd->k", self.last_bias, weights)
        with torch.inference_mode():
            torch.baddbmm(biases[0], candidates.expand(self.count, -1, -1), self.first_action, out=outputs[0]).relu_()
            for (weight, _), bias, x, out in zip(self.hidden, biases[1:], outputs[:-1], outputs[1:]):
                torch.baddbmm(bias, x, weight, out=out).relu_()
        values = np.matmul(last, folded)[:, :, 0]
        values += constant[:, None]
        return values


def reference_values(net, states: torch.Tensor, actions: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """ψ(s, a)ᵀ w through the plain stacked MLP (teacher bank or student): (K, M) for states and actions (M, ·)."""
    with torch.inference_mode():
        psi = net.psi(states.float(), actions.float())  # (K, M, d)
        return torch.einsum("kmd,kd->km", psi, weights.float())


def _sample_actions(rng, count: int, own_actions: np.ndarray, uniform_actions, config: DistillConfig) -> np.ndarray:
    """`count` actions in Z: the share `local_fraction` around the transitions' own actions (spread
    `local_std` x half the difference of two uniform draws over the bound), the rest uniform over the bound."""
    local = int(round(config.local_fraction * count))
    out = np.asarray(uniform_actions(rng, count), dtype=np.float32).reshape(count, -1)
    if local:
        centres = own_actions[rng.integers(0, len(own_actions), size=local)]
        spread = np.asarray(uniform_actions(rng, local)) - np.asarray(uniform_actions(rng, local))
        out[:local] = centres + config.local_std * 0.5 * spread.reshape(local, -1)
    return out.astype(np.float32)


def _teacher_psi(bank, states: np.ndarray, actions: np.ndarray, chunk: int = 4096) -> torch.Tensor:
    out = []
    with torch.inference_mode():
        for start in range(0, len(states), chunk):
            part = slice(start, start + chunk)
            out.append(bank.psi(torch.from_numpy(states[part]), torch.from_numpy(actions[part])))
    return torch.cat(out, dim=1)  # (K, M, d)


def distill(bank, states_z, actions_z, uniform_actions, config: DistillConfig | None = None):
    """Train a `PsiStudent` on `bank`'s ψ. states_z (M, ds) and actions_z (M, da): the pretraining transitions' states
    and actions in Z; uniform_actions(rng, count) → (count, da): actions drawn uniformly over the task's bound, in Z
    (`uniform_actions_in_z`), as GPI's uniform candidates. Returns (student, report):
    the report has held-out R² of ψ per module and GPI agreement / regret of the student's argmax against the
    teacher's over held-out states (256 candidates each, w = the bank's first reward family and 3 random w)."""
    config = config or DistillConfig()
    states_z = np.asarray(states_z, dtype=np.float32)
    actions_z = np.asarray(actions_z, dtype=np.float32)
    shape = bank.shape
    if states_z.ndim != 2 or states_z.shape[1] != shape.state_dim or len(states_z) < 10:
        raise ValueError(f"distill: states_z: expected (M >= 10, {shape.state_dim}), got {states_z.shape}")
    if actions_z.ndim != 2 or actions_z.shape[1] != shape.action_dim:
        raise ValueError(f"distill: actions_z: expected (M, {shape.action_dim}), got {actions_z.shape}")
    probe = np.asarray(uniform_actions(np.random.default_rng(0), 2))
    if probe.shape != (2, shape.action_dim) or not np.isfinite(probe).all():
        raise ValueError(f"distill: uniform_actions: expected finite (count, {shape.action_dim}), got {probe.shape}")
    rng = np.random.default_rng(config.seed)
    order = rng.permutation(len(states_z))
    cut = max(1, int(round(config.held_out * len(order))))
    held_states, train_states = states_z[order[:cut]], states_z[order[cut:]]
    spread = train_states.std(axis=0) + 1e-6

    def draw_states(count):
        picked = train_states[rng.integers(0, len(train_states), size=count)].copy()
        jitter = rng.random(count) < 0.5
        picked[jitter] += rng.normal(size=(int(jitter.sum()), shape.state_dim)) * config.state_noise * spread
        return picked.astype(np.float32)

    group = config.actions_per_state
    groups = max(1, config.samples // group)
    states = np.repeat(draw_states(groups), group, axis=0)  # (G·A, ds): A actions at each drawn state
    actions = _sample_actions(rng, groups * group, actions_z, uniform_actions, config)
    targets = _teacher_psi(bank, states, actions)  # (K, G·A, d)
    mean, std = targets.mean(dim=1, keepdim=True), targets.std(dim=1, keepdim=True) + 1e-6
    normalised = ((targets - mean) / std).reshape(bank.count, groups, group, -1)
    # What GPI ranks at one state is ψ's variation over actions: weighted by its own spread, not the states'.
    within = normalised - normalised.mean(dim=2, keepdim=True)
    within_scale = within.reshape(bank.count, -1, within.shape[-1]).std(dim=1).reshape(bank.count, 1, 1, -1) + 1e-6
    student_shape = dataclasses.replace(shape, psi_hidden=tuple(config.hidden))
    student = PsiStudent(student_shape, bank.names, psi_fingerprint(bank), seed=config.seed)
    inputs = torch.cat([torch.from_numpy(states), torch.from_numpy(actions)], dim=-1).reshape(groups, group, -1)
    per_batch = max(1, config.batch_size // group)
    optimizer = torch.optim.Adam(student.psi_net.parameters(), lr=config.learning_rate)
    generator = torch.Generator().manual_seed(config.seed)
    losses = []
    for step in range(config.steps):
        for settings in optimizer.param_groups:
            settings["lr"] = config.learning_rate * 0.5 * (1 + math.cos(math.pi * step / config.steps))
        index = torch.randint(0, groups, (per_batch,), generator=generator)
        guess = student.psi_net(inputs[index].reshape(per_batch * group, -1)).reshape(bank.count, per_batch, group, -1)
        error = guess - normalised[:, index]
        centred = (error - error.mean(dim=2, keepdim=True)) / within_scale
        loss = (error**2).mean() + (centred**2).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if step % 500 == 0 or step == config.steps - 1:
            losses.append(float(loss.detach()))
    with torch.no_grad():  # fold the normalisation into the last layer: ψ̂ = std ⊙ y + mean
        student.psi_net.weights[-1].mul_(std)
        student.psi_net.biases[-1].mul_(std).add_(mean)
    student.eval()
    report = {"config": config.to_dict(), "loss_normalised": losses, "transitions": int(len(states_z))}
    report.update(_held_out_report(bank, student, held_states, actions_z, uniform_actions, config, rng))
    return student, report


def _held_out_report(
    bank, student, held_states, actions_z, uniform_actions, config, rng, candidates: int = 256
) -> dict:
    count = min(len(held_states), 2048)
    states = held_states[:count]
    actions = _sample_actions(rng, count, actions_z, uniform_actions, config)
    with torch.inference_mode():
        teacher = bank.psi(torch.from_numpy(states), torch.from_numpy(actions))
        guess = student.psi(torch.from_numpy(states), torch.from_numpy(actions))
    residual = ((teacher - guess) ** 2).sum(dim=(1, 2))
    total = ((teacher - teacher.mean(dim=1, keepdim=True)) ** 2).sum(dim=(1, 2))
    r2 = (1 - residual / total.clamp_min(1e-12)).tolist()
    weight_sets = [bank.reward_weights.detach()[:, 0].float()]
    weight_sets += [torch.from_numpy(rng.normal(size=weight_sets[0].shape).astype(np.float32)) for _ in range(3)]
    same, regrets = [], []
    for state in states[: min(count, 64)]:
        cands = torch.from_numpy(_sample_actions(rng, candidates, actions_z, uniform_actions, config))
        repeated = torch.from_numpy(np.repeat(state[None], candidates, axis=0))
        for w in weight_sets:
            exact = reference_values(bank, repeated, cands, w).max(dim=0).values.numpy()
            screened = reference_values(student, repeated, cands, w).max(dim=0).values.numpy()
            picked = int(np.argmax(screened))
            same.append(picked == int(np.argmax(exact)))
            spread = exact.max() - np.median(exact)
            regrets.append(float((exact.max() - exact[picked]) / spread) if spread > 0 else 0.0)
    return {
        "held_out_states": int(count),
        "psi_r2": [round(float(v), 5) for v in r2],
        "agreement": float(np.mean(same)),
        "regret_mean": float(np.mean(regrets)),
        "regret_max": float(np.max(regrets)),
        "decisions": len(same),
    }


def uniform_actions_in_z(representation, task_spec):
    """(rng, count) → (count, da) float32: robot actions uniform over the task's bound, mapped into Z (as GPI's
    uniform candidates)."""
    low, high = np.asarray(task_spec.low, float), np.asarray(task_spec.high, float)

    def draw(rng, count):
        robot = rng.uniform(low, high, size=(int(count), low.size))
        return np.asarray(representation.action_to_z(robot), dtype=np.float32).reshape(int(count), -1)

    return draw


# ----------------------------------------------------------------------------------------------- files
def student_path(checkpoint_path) -> Path:
    """Where the student of a checkpoint lives by convention: beside it, `<checkpoint>.student.pt`."""
    return Path(str(checkpoint_path) + STUDENT_SUFFIX)


def _digest(state: dict) -> str:
    digest = hashlib.sha256()
    for name in sorted(state):
        data = state[name].detach().cpu().contiguous().reshape(-1)
        digest.update(f"{name}|{data.dtype}|{tuple(state[name].shape)}|".encode())
        digest.update(data.view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def save_student(student: PsiStudent, path, report: dict | None = None) -> Path:
    """Write the student atomically (temporary file in the same folder, then `os.replace`)."""
    path = Path(path)
    state = {k: v.detach().cpu().clone() for k, v in student.psi_net.state_dict().items()}
    for name, tensor in state.items():
        if not bool(torch.isfinite(tensor).all()):
            raise ValueError(f"save_student {path}: tensor 'student_state.{name}' holds NaN or infinite values")
    payload = {
        "format": STUDENT_FORMAT,
        "format_version": STUDENT_FORMAT_VERSION,
        "shape": student.shape.to_dict(),
        "activities": list(student.names),
        "teacher_psi_sha256": student.teacher_psi_sha256,
        "student_state": state,
        "report": _plain(report or {}),
        "sha256": _digest(state),
    }
    return write_torch_atomic(payload, path)


def _plain(value):
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise ValueError(f"save_student: report value of type {type(value).__name__} is not a plain value")


def load_student(path, bank=None) -> PsiStudent:
    """The student in `path`; with `bank`, refused unless it was distilled from exactly that bank's ψ (same module
    names, dimensions and ψ weights). Errors name the file and the field."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"student: no such file {path}")
    payload = read_torch_payload(path, "student", STUDENT_FORMAT, STUDENT_FORMAT_VERSION, STUDENT_FIELDS)
    state = payload["student_state"]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError(f"student {path}: field 'student_state' is not a dict of tensors")
    if _digest(state) != payload["sha256"]:
        raise ValueError(f"student {path}: field 'sha256' does not match the tensors (the file is corrupted)")
    for name, tensor in state.items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise ValueError(f"student {path}: tensor 'student_state.{name}' holds NaN or infinite values")
    try:
        shape = ModuleShape.from_dict(payload["shape"])
    except (KeyError, TypeError, ValueError) as error:
        raise ValueError(f"student {path}: field 'shape' is not a module shape ({error})") from None
    names = payload["activities"]
    if not isinstance(names, list) or not names:
        raise ValueError(f"student {path}: field 'activities' is {names!r}, expected a non-empty list of names")
    if bank is not None:
        for field_name, have, want in (
            ("activities", list(names), list(bank.names)),
            ("shape.state_dim", shape.state_dim, bank.shape.state_dim),
            ("shape.action_dim", shape.action_dim, bank.shape.action_dim),
            ("shape.feature_dim", shape.feature_dim, bank.shape.feature_dim),
            ("teacher_psi_sha256", payload["teacher_psi_sha256"], psi_fingerprint(bank)),
        ):
            if have != want:
                raise ValueError(
                    f"student {path}: field {field_name!r} is {have!r} in the file but {want!r} for the modules "
                    "given (a student of other modules; distil it again from these)"
                )
    student = PsiStudent(shape, names, payload["teacher_psi_sha256"])
    try:
        student.psi_net.load_state_dict(state)
    except (RuntimeError, KeyError) as error:
        first = (str(error).strip().splitlines() or [type(error).__name__])[0]
        raise ValueError(f"student {path}: field 'student_state' does not fit its 'shape' ({first})") from None
    student.report = payload.get("report") or {}
    return student.eval()


def distill_for_checkpoint(checkpoint_path, transitions_path, task_spec=None, config: DistillConfig | None = None):
    """The student beside `checkpoint_path` (`student_path`): loaded when it is there and belongs to that checkpoint,
    else (absent, of other modules, or distilled with other settings than `config`) distilled from the checkpoint's ψ
    on the pretraining transitions at `transitions_path` (Z arrays) and saved there atomically. The actions are the
    task's (`task_spec`, else the checkpoint's) mapped into Z by the checkpoint's representation. Returns (student,
    path, created)."""
    from sf_policy.adl import Transitions
    from sf_policy.checkpoint import load_checkpoint

    config = config or DistillConfig()
    checkpoint = load_checkpoint(checkpoint_path)
    bank = checkpoint.bank()
    path = student_path(checkpoint_path)
    if path.exists():
        try:
            student = load_student(path, bank)
        except ValueError as error:
            if "teacher_psi_sha256" not in str(error) and "'activities'" not in str(error):
                raise  # a corrupted file is an error; a stale student (other modules) is replaced below
        else:
            if student.report.get("config") == config.to_dict():
                return student, path, False
            # distilled with other settings: replaced below
    spec = task_spec if task_spec is not None else checkpoint.make_task_spec()
    representation = checkpoint.make_representation()
    transitions = Transitions.load(transitions_path)
    student, report = distill(
        bank, transitions.state, transitions.action, uniform_actions_in_z(representation, spec), config
    )
    save_student(student, path, report)
    student.report = report
    return student, path, True
