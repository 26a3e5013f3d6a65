"""Skill modules: cumulant networks φ_k and successor-feature networks ψ_k, stacked into one bank.

Every module k has
  φ_k(s, a) ∈ R^d  an encoder–decoder MLP with two hidden layers of 256 (Table 3),
  ψ_k(s, a) ∈ R^d  an MLP with three hidden layers of 256 (Table 3),
  w_k ∈ R^d        its ADL reward weights (r ≈ φ_kᵀ w_k),
on inputs (s, a) in the shared space Z. The project uses vector SFs, so module k's
value is Q_k(s, a) = ψ_k(s, a)ᵀ w.

`ModuleBank` stores the K modules' weights stacked along a leading module axis, so one batched
matmul evaluates all modules at once (no Python loop over modules). That is what makes GPI
(eq. 10) cheap, and it also trains all modules in one optimiser step (Adam is element-wise, so
stacked training is the same as K independent trainings with their own data).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn


@dataclass(frozen=True)
class ModuleShape:
    """Dimensions of every module in a bank (all modules share them)."""

    state_dim: int
    action_dim: int
    feature_dim: int = 16  # d; not given by the paper, own choice
    phi_hidden: tuple = (256, 256)  # Table 3
    psi_hidden: tuple = (256, 256, 256)  # Table 3
    # Names of the reward families φ is trained to predict (one weight vector w_k,j per family j);
    # sf_policy.adl.rewards defines them.
    rewards: tuple = ("goal-distance",)

    def __post_init__(self):
        for name in ("state_dim", "action_dim", "feature_dim"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value > 0):
                raise ValueError(f"ModuleShape.{name}: expected a positive integer, got {value!r}")
        for name in ("phi_hidden", "psi_hidden"):
            value = tuple(getattr(self, name))
            if not value or any(int(h) <= 0 for h in value):
                raise ValueError(f"ModuleShape.{name}: expected positive layer sizes, got {value!r}")
            object.__setattr__(self, name, tuple(int(h) for h in value))
        rewards = tuple(str(r) for r in self.rewards)
        if not rewards or len(set(rewards)) != len(rewards):
            raise ValueError(f"ModuleShape.rewards: expected distinct reward family names, got {self.rewards!r}")
        object.__setattr__(self, "rewards", rewards)

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict) -> "ModuleShape":
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items()})


class StackedMLP(nn.Module):
    """K independent MLPs with identical layer sizes, evaluated together.

    Weights are (K, in, out), biases (K, 1, out). `forward(x)` takes x of shape (K, M, in), or
    (M, in) shared by all K members (broadcast without copying), and returns (K, M, out).
    Hidden activations are ReLU; the last layer is linear.
    """

    def __init__(self, count: int, in_dim: int, hidden: tuple, out_dim: int, generator=None):
        super().__init__()
        if count <= 0:
            raise ValueError(f"StackedMLP.count: expected a positive number of modules, got {count}")
        sizes = [in_dim, *hidden, out_dim]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
            # Same scheme as torch.nn.Linear's default initialisation, drawn per member.
            bound = 1.0 / math.sqrt(fan_in)
            weight = (torch.rand(count, fan_in, fan_out, generator=generator) * 2 - 1) * bound
            bias = (torch.rand(count, 1, fan_out, generator=generator) * 2 - 1) * bound
            self.weights.append(nn.Parameter(weight))
            self.biases.append(nn.Parameter(bias))

    @property
    def count(self) -> int:
        return self.weights[0].shape[0]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        last = len(self.weights) - 1
        for i, (weight, bias) in enumerate(zip(self.weights, self.biases)):
            # (M, in) @ (K, in, out) broadcasts to (K, M, out); (K, M, in) uses bmm.
            x = torch.baddbmm(bias, x, weight) if x.dim() == 3 else torch.matmul(x, weight) + bias
            if i < last:
                x = torch.relu(x)
        return x

    def member(self, k: int) -> nn.Sequential:
        """Member k as an ordinary `nn.Sequential` of `nn.Linear` (a copy, for checks and export)."""
        layers = []
        last = len(self.weights) - 1
        for i, (weight, bias) in enumerate(zip(self.weights, self.biases)):
            linear = nn.Linear(weight.shape[1], weight.shape[2])
            with torch.no_grad():
                linear.weight.copy_(weight[k].T)
                linear.bias.copy_(bias[k, 0])
            layers.append(linear)
            if i < last:
                layers.append(nn.ReLU())
        return nn.Sequential(*layers)


class ModuleBank(nn.Module):
    """K skill modules (φ_k, ψ_k, w_k) with stacked weights.

    Shapes: states (…, ds), actions (…, da) in Z. `features(s, a)` with s, a of shape (K, M, ·)
    (each module its own inputs, as in training) or (M, ·) (the same inputs for every module, as
    at decision time) returns φ and ψ of shape (K, M, d).
    """

    def __init__(self, shape: ModuleShape, names, seed: int = 0):
        super().__init__()
        names = [str(n) for n in names]
        if not names:
            raise ValueError("ModuleBank.names: expected at least one module name")
        if len(set(names)) != len(names):
            raise ValueError(f"ModuleBank.names: module names must be unique, got {names}")
        self.shape = shape
        self.names = names
        generator = torch.Generator().manual_seed(int(seed))
        in_dim = shape.state_dim + shape.action_dim
        count = len(names)
        self.phi_net = StackedMLP(count, in_dim, shape.phi_hidden, shape.feature_dim, generator)
        self.psi_net = StackedMLP(count, in_dim, shape.psi_hidden, shape.feature_dim, generator)
        # w_k,j (K, families, d) initialised small, as in SFQL (U(-0.01, 0.01)).
        self.reward_weights = nn.Parameter(
            (torch.rand(count, len(shape.rewards), shape.feature_dim, generator=generator) * 2 - 1) * 0.01
        )

    @property
    def count(self) -> int:
        return len(self.names)

    def _inputs(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        if states.shape[-1] != self.shape.state_dim:
            raise ValueError(f"states: expected last dimension {self.shape.state_dim}, got shape {tuple(states.shape)}")
        if actions.shape[-1] != self.shape.action_dim:
            raise ValueError(
                f"actions: expected last dimension {self.shape.action_dim}, got shape {tuple(actions.shape)}"
            )
        if states.shape[:-1] != actions.shape[:-1]:
            raise ValueError(f"states {tuple(states.shape)} and actions {tuple(actions.shape)} disagree in batch shape")
        if states.dim() == 3 and states.shape[0] != self.count:
            raise ValueError(f"states: a leading module axis must have {self.count} entries, got {states.shape[0]}")
        return torch.cat([states, actions], dim=-1)

    def phi(self, states, actions) -> torch.Tensor:
        return self.phi_net(self._inputs(states, actions))

    def psi(self, states, actions) -> torch.Tensor:
        return self.psi_net(self._inputs(states, actions))

    def features(self, states, actions):
        x = self._inputs(states, actions)
        return self.phi_net(x), self.psi_net(x)

    def psi_candidates(self, states: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        """ψ for B states × N candidate actions under every module: (K, B, N, d).

        states (B, ds), candidates (B, N, da) or (N, da) shared by all states.
        """
        if states.dim() != 2:
            raise ValueError(f"states: expected (B, ds), got shape {tuple(states.shape)}")
        batch = states.shape[0]
        if candidates.dim() == 2:
            candidates = candidates.unsqueeze(0).expand(batch, -1, -1)
        if candidates.dim() != 3 or candidates.shape[0] != batch:
            raise ValueError(f"candidates: expected (B={batch}, N, da) or (N, da), got shape {tuple(candidates.shape)}")
        n = candidates.shape[1]
        flat_states = states.unsqueeze(1).expand(-1, n, -1).reshape(batch * n, -1)
        psi = self.psi(flat_states, candidates.reshape(batch * n, -1))
        return psi.reshape(self.count, batch, n, -1)

    def select(self, indices) -> "ModuleBank":
        """A new bank with the modules at `indices` (copies of their weights)."""
        indices = [int(i) for i in indices]
        for i in indices:
            if not 0 <= i < self.count:
                raise ValueError(f"indices: module index {i} outside 0..{self.count - 1}")
        bank = ModuleBank(self.shape, [self.names[i] for i in indices])
        with torch.no_grad():
            for name, param in bank.named_parameters():
                param.copy_(dict(self.named_parameters())[name][indices])
        return bank

    def parameter_bytes(self) -> int:
        return sum(p.numel() * p.element_size() for p in self.parameters())


def _round_like(dtype: torch.dtype, values: np.ndarray) -> np.ndarray:
    """float32 `values` rounded as a copy into a `dtype` tensor rounds them (round to nearest even), in
    numpy: reading a few values back from torch costs more. Finite values only."""
    if dtype == torch.float32:
        return values.astype(np.float32)
    if dtype != torch.bfloat16:
        raise ValueError(f"dtype: expected torch.float32 or torch.bfloat16, got {dtype}")
    bits = np.ascontiguousarray(values, dtype=np.float32).view(np.uint32)
    rounded = (bits + np.uint32(0x7FFF) + ((bits >> np.uint32(16)) & np.uint32(1))) & np.uint32(0xFFFF0000)
    return rounded.view(np.float32)


def _relu_inplace(x: torch.Tensor) -> torch.Tensor:
    """ReLU in place by clearing values whose sign bit is set (integer view of the same memory).

    Exact for every finite value (−0 becomes +0); a NaN with the sign bit set becomes 0. Integer clamps
    are vectorised natively, where ATen's bfloat16 ReLU converts each element to float and back
    (measured ≈3× slower on a (32, 256, 256) bfloat16 tensor on this project's 2-core AMX machine).
    """
    view = {
        torch.bfloat16: torch.int16,
        torch.float16: torch.int16,
        torch.float32: torch.int32,
        torch.float64: torch.int64,
    }.get(x.dtype)
    if view is None:
        return x.relu_()
    x.view(view).clamp_min_(0)
    return x


def _torch_matmul(x: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """np.matmul(x, weight) for float32 arrays, through torch's BLAS (zero-copy views; no autograd)."""
    with torch.inference_mode():
        return torch.matmul(torch.from_numpy(x), torch.from_numpy(weight)).numpy()


class PsiValuePass:
    """Module values Q_k(s, a_n) = ψ_k(s, a_n)ᵀ w_k for ONE state and N candidate actions, built for speed.

    The same function as `ModuleBank.psi_candidates` followed by the contraction with w (the reference
    evaluation), rearranged without changing it:
      * the first layer on [s; a] splits into W_s s + b (once per decision, float32) + W_a a (per candidate);
      * the last layer folds into w: ψ_kᵀ w_k = h_k (W_k w_k) + b_kᵀ w_k, one matrix–vector product per module
        (`fold`, float32 numpy, computed once per decision and shared by passes of both precisions);
      * every layer is one batched GEMM over all modules into preallocated buffers, with the bias folded
        into the GEMM: each activation buffer carries a constant-1 column (and zero padding to an
        aligned width) and each weight matrix the bias as the matching row; ReLU in place; no autograd.
    `dtype` float32 reproduces the reference up to float rounding order; bfloat16 runs the GEMMs on
    AMX/AVX512-BF16 units (≈0.4 % relative error in Q), meant for screening candidates (`sf_policy.gpi`).
    Weights are copied at construction; call `refresh()` after the bank's ψ weights change.
    """

    # Padding of the GEMM inner dimension (the constant-1 column plus zeros): 32 keeps bfloat16 AMX tiles
    # aligned, measured faster than baddbmm's separate bias pass; 16 floats are one AVX-512 register.
    PAD = {torch.bfloat16: 32, torch.float32: 16}
    SMALL = 32  # float32 passes on at most this many candidates skip the buffers (`_run_small`)
    NUMPY_ROWS = 10  # ... and their hidden-layer products run in numpy up to this many candidates, else in torch

    def __init__(self, bank: "ModuleBank", dtype: torch.dtype = torch.float32):
        if dtype not in self.PAD:
            raise ValueError(f"PsiValuePass.dtype: expected torch.float32 or torch.bfloat16, got {dtype}")
        if len(bank.psi_net.weights) < 2:
            raise ValueError("PsiValuePass: the ψ network needs at least one hidden layer")
        self.bank = bank
        self.dtype = dtype
        self.state_dim = bank.shape.state_dim
        self.action_dim = bank.shape.action_dim
        self._buffers: dict = {}
        self._last_views = None  # ((count, n), views) of the latest call
        self.refresh()

    def refresh(self) -> None:
        """Copy the bank's current ψ weights into the decision layout."""
        ds, dt, pad = self.state_dim, self.dtype, self.PAD[self.dtype]
        with torch.no_grad():
            # Copies (clone): the decision layout must not alias the trainable parameters.
            weights = [w.detach().float().clone() for w in self.bank.psi_net.weights]
            biases = [b.detach().float().clone() for b in self.bank.psi_net.biases]
            count, width = weights[0].shape[0], weights[0].shape[2]
            self.count = count
            # W_s s + b for all modules as one (1, ds) x (ds, K·H1) product.
            self.first_state = weights[0][:, :ds, :].permute(1, 0, 2).reshape(ds, count * width).contiguous()
            self.first_bias = biases[0].reshape(1, count * width).contiguous()
            # (K, da + 1, H1): the last row receives W_s s + b at each decision.
            self.first_action = torch.cat([weights[0][:, ds:, :], torch.zeros_like(biases[0])], dim=1).to(dt)
            self.hidden = []
            for weight, bias in zip(weights[1:-1], biases[1:-1]):
                fan_in, fan_out = weight.shape[1], weight.shape[2]
                augmented = torch.zeros(count, fan_in + pad, fan_out)
                augmented[:, :fan_in] = weight
                augmented[:, fan_in] = bias[:, 0]
                self.hidden.append(augmented.to(dt))
            self.last_weight = weights[-1].numpy().copy()  # (K, H, d) float32
            self.last_bias = biases[-1][:, 0, :].numpy().copy()  # (K, d) float32
            # float32 numpy layers for few candidates (see `values`): (K, fan_in, fan_out) and (K, 1, fan_out)
            self._small_layers = [
                (w[:, ds:, :].numpy().copy() if i == 0 else w.numpy().copy(), b.numpy().copy())
                for i, (w, b) in enumerate(zip(weights[:-1], biases[:-1]))
            ]
        self._module_layouts = {}

    def fold(self, weights: np.ndarray) -> tuple:
        """(W_k w_k (K, H), b_kᵀ w_k (K,)) for weights (K, d) float32: the folded last layer."""
        weights = np.asarray(weights, dtype=np.float32)
        if weights.shape != self.last_bias.shape:
            raise ValueError(f"weights: expected shape {self.last_bias.shape}, got {weights.shape}")
        folded = np.matmul(self.last_weight, weights[:, :, None])[:, :, 0]
        return folded, np.einsum("kd,kd->k", self.last_bias, weights)

    def _layout(self, module: int | None) -> tuple:
        """The weights of all modules (None) or of one module, as views made once."""
        layout = self._module_layouts.get(module)
        if layout is None:
            part = slice(None) if module is None else slice(module, module + 1)
            first_action = self.first_action[part]
            # (weights, the row that receives W_s s + b, the hidden weights, the module slice)
            layout = (first_action, first_action[:, -1:, :], [w[part] for w in self.hidden], part)
            self._module_layouts[module] = layout
        return layout

    def _buffers_for(self, count: int, n: int) -> tuple:
        """Contiguous buffers for `count` modules × n candidates.

        Storage is allocated for a power of two ≥ n, so that re-scoring sets of varying size reuse it
        (allocating costs ≈0.3 ms a call); the views are contiguous (strided GEMM outputs fall back to
        slow per-batch loops). When n changes, the constant-1 column and zero padding are rewritten.
        """
        if self._last_views is not None and self._last_views[0] == (count, n):
            return self._last_views[1]
        capacity = 1 << max(3, (n - 1).bit_length())
        entry = self._buffers.get((count, capacity))
        dt, pad = self.dtype, self.PAD[self.dtype]
        widths = [self.first_action.shape[2]] + [w.shape[2] for w in self.hidden]
        if entry is None:
            storage = [torch.empty(count * capacity * (self.action_dim + 1), dtype=dt)]
            storage += [torch.empty(count * capacity * (width + pad), dtype=dt) for width in widths]
            storage.append(torch.empty(count * capacity, dtype=dt))
            folded = torch.zeros(count, widths[-1] + pad, 1, dtype=dt)
            entry_stage = np.zeros((count, widths[-1] + 1), np.float32)  # float32 staging of the folded rows
            if len(self._buffers) >= 6:  # a few shapes (N, re-scoring sizes); memory stays bounded
                self._buffers.pop(next(iter(self._buffers)))
            entry = self._buffers[(count, capacity)] = {
                "storage": storage,
                "folded": folded,
                "n": None,
                "stage": entry_stage,
            }
        if entry["n"] != n:
            storage = entry["storage"]
            actions = storage[0][: count * n * (self.action_dim + 1)].view(count, n, self.action_dim + 1)
            actions[:, :, -1] = 1.0  # the bias row of the first layer
            layers = []
            for flat, width in zip(storage[1:-1], widths):
                layer = flat[: count * n * (width + pad)].view(count, n, width + pad)
                layer[:, :, width:] = 0.0
                layer[:, :, width] = 1.0  # the bias column of the next layer's GEMM
                layers.append(layer)
            values = storage[-1][: count * n].view(count, n, 1)
            folded = entry["folded"]
            # Views made once: slicing a tensor costs microseconds per call.
            outputs = [layer[:, :, :width] for layer, width in zip(layers, widths)]
            stage = entry["stage"]
            entry["views"] = (
                actions,
                actions[:, :, :-1],
                layers,
                outputs,
                folded,
                folded[:, : widths[-1] + 1, 0],
                stage,
                torch.from_numpy(stage),
                values,
                values.view(count, n),
            )
            entry["n"] = n
        self._last_views = ((count, n), entry["views"])
        return entry["views"]

    def state_part(self, state: torch.Tensor) -> torch.Tensor:
        """W_s s + b of every module, (K, 1, H1) float32; once per decision, shared by both precisions."""
        if state.shape != (self.state_dim,):
            raise ValueError(f"state: expected shape ({self.state_dim},), got {tuple(state.shape)}")
        return torch.addmm(self.first_bias, state.reshape(1, -1), self.first_state).view(self.count, 1, -1)

    @torch.inference_mode()
    def __call__(
        self,
        state: torch.Tensor,
        candidates: torch.Tensor,
        weights: torch.Tensor,
        modules: torch.Tensor | None = None,
        offsets: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """state (ds,), candidates (N, da), weights (K, d), float32 → Q (K, N) float32.

        modules: optional index tensor; then only those modules are evaluated and rows follow its order.
        offsets: optional (K,) guesses of the values (e.g. the last decision's); Q − offset is what the
        GEMM rounds to `dtype`, so values close to the guess keep fine resolution in bfloat16 (a rounding
        step of 2⁻⁸·|Q − offset| instead of 2⁻⁸·|Q|). The result does not depend on them otherwise.
        """
        if offsets is not None and offsets.shape != (weights.shape[0],):
            raise ValueError(f"offsets: expected shape ({weights.shape[0]},), got {tuple(offsets.shape)}")
        folded, constant = self.fold(weights.detach().float().numpy())  # checks the weights' shape
        values = self.values(
            self.state_part(state.float()),
            candidates,
            folded,
            constant,
            None if modules is None else modules.tolist(),
            None if offsets is None else offsets.detach().float().numpy(),
        )
        return torch.from_numpy(values)

    def values(
        self,
        state_part: torch.Tensor,
        candidates: torch.Tensor,
        folded: np.ndarray,
        constant: np.ndarray,
        modules: list | None = None,
        offsets: np.ndarray | None = None,
    ) -> np.ndarray:
        """The pass on prepared inputs (`state_part`, `fold`): Q (K, N) float32 numpy, a fresh array.

        modules: optional list of module indices; then only those rows are evaluated, in that order
        (module by module on views of the stacked weights: a gather would copy them).
        """
        if candidates.dim() != 2 or candidates.shape[1] != self.action_dim:
            raise ValueError(f"candidates: expected (N, {self.action_dim}), got {tuple(candidates.shape)}")
        if self.dtype == torch.float32 and candidates.shape[0] <= self.SMALL:  # offsets round nothing in float32
            return self._run_small(modules, state_part, candidates, folded, constant)
        with torch.inference_mode():
            if modules is None:
                return self._run(None, state_part, candidates, folded, constant, offsets)
            rows = [self._run(k, state_part, candidates, folded, constant, offsets) for k in modules]
        return np.concatenate(rows, axis=0) if rows else np.empty((0, candidates.shape[0]), np.float32)

    def _run_small(self, modules, state_part, candidates, folded, constant) -> np.ndarray:
        """float32 for few candidates (re-scoring), without the buffers' bookkeeping: the elementwise steps in
        numpy (its per-operation cost is a fraction of torch's at these sizes), the products of more than
        `NUMPY_ROWS` rows through torch's BLAS (MKL): numpy's OpenBLAS ran (3, 16..32, 256) x (3, 256, 256)
        products 3x slower than MKL on an AVX2 AMD EPYC (docs/speed-gpi.md), and as fast at <= 10 rows."""
        rows = slice(None) if modules is None else np.asarray(modules, dtype=np.intp)
        (first, _), *hidden = self._small_layers
        matmul = np.matmul if candidates.shape[0] <= self.NUMPY_ROWS else _torch_matmul
        x = np.matmul(candidates.numpy(), first[rows])  # (K', n, H1): an inner dimension of da, cheap
        x += state_part.numpy()[rows]
        np.maximum(x, 0.0, out=x)
        for weight, bias in hidden:
            x = matmul(x, weight if modules is None else weight[rows])
            x += bias[rows]
            np.maximum(x, 0.0, out=x)
        return np.matmul(x, folded[rows][:, :, None])[:, :, 0] + constant[rows][:, None]

    def _run(self, module, state_part, candidates, folded, constant, offsets) -> np.ndarray:
        first_action, state_row, hidden, part = self._layout(module)
        count = first_action.shape[0]
        (
            actions,
            action_columns,
            layers,
            outputs,
            folded_buffer,
            folded_rows,
            stage,
            stage_tensor,
            values,
            flat_values,
        ) = self._buffers_for(count, candidates.shape[0])
        state_row.copy_(state_part[part])  # into the bias row of the first layer (our own copy)
        action_columns.copy_(candidates.expand(count, -1, -1))
        torch.bmm(actions, first_action, out=outputs[0])
        x = _relu_inplace(layers[0])  # the constant-1 column and the zero padding are unchanged by ReLU
        for weight, out, layer in zip(hidden, outputs[1:], layers[1:]):
            torch.bmm(x, weight, out=out)
            x = _relu_inplace(layer)
        # The row after the folded vector meets the constant-1 column: it carries (rounded) bᵀw − offset,
        # so the GEMM subtracts the offset in its float32 accumulator; the same rounded value is added back
        # here in float32. Without offsets the row holds 0 and bᵀw is added in float32.
        constant = constant[part].astype(np.float32)
        stage[:, :-1] = folded[part]
        if offsets is not None:
            stage[:, -1] = constant - offsets[part]
            constant = constant - _round_like(self.dtype, stage[:, -1])  # what the GEMM adds, after rounding
        else:
            stage[:, -1] = 0.0
        folded_rows.copy_(stage_tensor)  # rounds to the pass's dtype
        if self.dtype == torch.float32:
            # numpy's batched matrix-vector product: torch.bmm with one output column took ≈0.15 ms for
            # (3, 256, 128) x (3, 128, 1) on an AVX2 AMD EPYC, numpy ≈15 µs (docs/speed-gpi.md).
            return np.matmul(x.numpy(), folded_buffer.numpy())[:, :, 0] + constant[:, None]
        torch.bmm(x, folded_buffer, out=values)
        return flat_values.float().numpy() + constant[:, None]
