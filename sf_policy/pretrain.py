"""Offline pretraining of skill modules on ADL transitions (Algorithm 1, stage 1).

For every module k, on batches of its own transitions (s, a, r, s', a', done) in Z, r holding one reward
per family j (the activity's own rewards, `sf_policy.adl.rewards`):
  L_φ = Σ_j ‖r_j − φ_k(s, a)ᵀ w_k,j‖² / J                     (trains φ_k and w_k,j)
  L_ψ = ‖sg[φ_k(s, a)] + γ (1 − done) ψ̄_k(s', a') − ψ_k(s, a)‖²  (trains ψ_k only)
with a′ the demonstrated next action (policy evaluation of the human policy), ψ̄ a Polyak-averaged
target network (τ = 0.005), γ = 0.99, Adam 3e-4, batch 128 (Table 3); sg = stop-gradient, so φ is
trained only by the reward loss (as MSFA does, Carvalho et al. 2023).

All K modules train together in one stacked pass (`ModuleBank`); each draws its batch from its own
data. The grouping of activities into modules decides the model: one module per activity
(modular), one module on the pooled activities (non-modular ablation), or one activity alone.
"""

from __future__ import annotations

import copy
import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from sf_policy.adl.rewards import ACTIVITY_REWARDS
from sf_policy.checkpoint import Checkpoint, check_matches, load_checkpoint, save_checkpoint, to_plain
from sf_policy.networks import ModuleBank, ModuleShape
from sf_policy.threads import pin_native_threads

GROUPINGS = ("modular", "pooled")
TRANSITION_FIELDS = ("state", "action", "reward", "next_state", "next_action", "done")


@dataclass(frozen=True)
class PretrainConfig:
    # Gradient steps (all modules take each step together). ~4 ms per module-step on one idle core of
    # this CPU, ~13 ms under a load average of 5: 10,000 steps keep one module under 2 minutes.
    steps: int = 10000
    batch_size: int = 128  # Table 3
    learning_rate: float = 3e-4  # Table 3
    gamma: float = 0.99  # Table 3
    tau: float = 0.005  # Table 3
    feature_dim: int = 16  # d; own choice, the paper gives none
    phi_hidden: tuple = (256, 256)
    psi_hidden: tuple = (256, 256, 256)
    reward_loss_weight: float = 1.0
    # The rewards φ learns to predict: the activity's own (default) or, for the labelled known-reward
    # variant, the goal distance that equals the surgical reward.
    reward_families: tuple = ACTIVITY_REWARDS
    checkpoint_every: int = 2000  # M: save every M steps when an output path is given
    log_every: int = 200
    # One thread: on a shared 2-core machine, two OpenMP threads spin-wait on each other; measured
    # 22 ms/step with 1 thread vs 271 ms/step with 2 under a load average of 8.
    threads: int = 1
    seed: int = 0

    def __post_init__(self):
        for name in ("steps", "batch_size", "checkpoint_every", "log_every", "threads"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value > 0):
                raise ValueError(f"PretrainConfig.{name}: expected a positive integer, got {value!r}")
        if not 0 < self.gamma < 1:
            raise ValueError(f"PretrainConfig.gamma: expected a value in (0, 1), got {self.gamma}")
        if not 0 < self.tau <= 1:
            raise ValueError(f"PretrainConfig.tau: expected a value in (0, 1], got {self.tau}")
        if not self.learning_rate > 0:
            raise ValueError(f"PretrainConfig.learning_rate: expected a positive number, got {self.learning_rate}")
        families = tuple(str(f) for f in self.reward_families)
        if not families or len(set(families)) != len(families):
            raise ValueError(f"PretrainConfig.reward_families: expected distinct names, got {self.reward_families!r}")
        object.__setattr__(self, "reward_families", families)

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}

    # Fields a resumed run must share with the run that wrote the checkpoint (steps may grow).
    RESUME_FIELDS = (
        "batch_size",
        "learning_rate",
        "gamma",
        "tau",
        "feature_dim",
        "phi_hidden",
        "psi_hidden",
        "reward_loss_weight",
        "reward_families",
        "seed",
    )


@dataclass
class PretrainResult:
    bank: ModuleBank
    step: int
    history: list = field(default_factory=list)  # dicts: step, loss_psi, loss_phi per module
    seconds: float = 0.0
    resumed_from: int = 0

    def summary(self) -> dict:
        last = self.history[-1] if self.history else {}
        return {
            "modules": list(self.bank.names),
            "steps": self.step,
            "resumed_from": self.resumed_from,
            "seconds": round(self.seconds, 2),
            "loss_psi": last.get("loss_psi"),
            "loss_phi": last.get("loss_phi"),
            "parameter_bytes": self.bank.parameter_bytes(),
        }


def transitions_to_tensors(transitions, name: str = "transitions") -> dict:
    """Arrays of a `Transitions` (or a dict with the same fields) as float32 tensors, checked."""
    out = {}
    for key in TRANSITION_FIELDS:
        value = transitions[key] if isinstance(transitions, dict) else getattr(transitions, key, None)
        if value is None:
            raise ValueError(f"{name}: missing field {key!r}")
        array = np.asarray(value, dtype=np.float32)
        if not np.all(np.isfinite(array)):
            raise ValueError(f"{name}.{key}: contains NaN or Inf")
        out[key] = torch.from_numpy(np.ascontiguousarray(array))
    count = out["state"].shape[0]
    out["done"] = out["done"].reshape(-1)
    if out["reward"].dim() == 1:
        out["reward"] = out["reward"].reshape(-1, 1)
    for key, value in out.items():
        if value.shape[0] != count:
            raise ValueError(f"{name}.{key}: has {value.shape[0]} rows, expected {count} like 'state'")
    if count == 0:
        raise ValueError(f"{name}: holds no transitions")
    return out


def group_transitions(by_activity: dict, grouping: str = "modular", pooled_name: str = "pooled") -> dict:
    """Module name → transitions. 'modular': one module per activity; 'pooled': one on all of them."""
    if grouping not in GROUPINGS:
        raise ValueError(f"grouping: expected one of {GROUPINGS}, got {grouping!r}")
    if not by_activity:
        raise ValueError("by_activity: expected at least one activity")
    if grouping == "modular":
        return dict(by_activity)
    tensors = [transitions_to_tensors(t, name) for name, t in by_activity.items()]
    return {pooled_name: {k: torch.cat([t[k] for t in tensors]).numpy() for k in TRANSITION_FIELDS}}


def _polyak(target: torch.nn.Module, online: torch.nn.Module, tau: float) -> None:
    with torch.no_grad():
        for t, o in zip(target.parameters(), online.parameters()):
            t.mul_(1.0 - tau).add_(o, alpha=tau)


def losses(bank: ModuleBank, target_psi: torch.nn.Module, batch: dict, gamma: float):
    """Per-module (K,) TD loss L_ψ and reward loss L_φ for a stacked batch (K, B, ·)."""
    inputs = torch.cat([batch["state"], batch["action"]], dim=-1)
    phi = bank.phi_net(inputs)
    psi = bank.psi_net(inputs)
    with torch.no_grad():
        next_psi = target_psi(torch.cat([batch["next_state"], batch["next_action"]], dim=-1))
        td_target = phi.detach() + gamma * (1.0 - batch["done"]).unsqueeze(-1) * next_psi
    loss_psi = ((td_target - psi) ** 2).sum(-1).mean(-1)
    predicted_reward = torch.einsum("kbd,krd->kbr", phi, bank.reward_weights)
    reward = batch["reward"] if batch["reward"].dim() == 3 else batch["reward"].unsqueeze(-1)  # (K, B, families)
    loss_phi = ((reward - predicted_reward) ** 2).mean((-2, -1))
    return loss_psi, loss_phi


def _sample(data: list, batch_size: int, generator: torch.Generator) -> dict:
    picks = [torch.randint(0, d["state"].shape[0], (batch_size,), generator=generator) for d in data]
    return {key: torch.stack([d[key][i] for d, i in zip(data, picks)]) for key in TRANSITION_FIELDS}


def pretrain(
    modules: dict,
    config: PretrainConfig = PretrainConfig(),
    out_path=None,
    resume: bool = False,
    representation: dict | None = None,
    task_spec: dict | None = None,
    extra_config: dict | None = None,
    stop_after: int | None = None,
    progress_bar=None,
) -> PretrainResult:
    """Train one module per entry of `modules` (name → Transitions in Z).

    out_path: checkpoint written every `config.checkpoint_every` steps, on interruption
    (KeyboardInterrupt) and at the end. resume=True continues from out_path's step when it exists.
    representation/task_spec: stored in the checkpoint (Representation.to_dict(), TaskSpec fields).
    stop_after: stop (and checkpoint) after this many steps in this call, as if interrupted (tests).
    progress_bar: optional factory with tqdm's signature (total=, initial=, desc=, unit=) for a progress
    display with the losses; sf_policy does not import tqdm itself (docs/contracts.md layering).
    extra_config: stored with the config; on resume these entries must match too.
    """
    if not modules:
        raise ValueError("modules: expected at least one module (name → transitions)")
    pin_native_threads(config.threads)
    names = list(modules)
    data = [transitions_to_tensors(modules[n], f"modules[{n!r}]") for n in names]
    state_dim, action_dim = data[0]["state"].shape[1], data[0]["action"].shape[1]
    for name, d in zip(names, data):
        if d["state"].shape[1] != state_dim or d["action"].shape[1] != action_dim:
            raise ValueError(
                f"modules[{name!r}]: dims (ds={d['state'].shape[1]}, da={d['action'].shape[1]}) "
                f"differ from the first module's ({state_dim}, {action_dim})"
            )
        if d["next_state"].shape[1] != state_dim or d["next_action"].shape[1] != action_dim:
            raise ValueError(f"modules[{name!r}]: next_state/next_action dims differ from state/action")
        if d["reward"].shape[1] != len(config.reward_families):
            raise ValueError(
                f"modules[{name!r}]: {d['reward'].shape[1]} reward columns, expected one per family "
                f"of PretrainConfig.reward_families {config.reward_families}"
            )
    shape = ModuleShape(
        state_dim,
        action_dim,
        config.feature_dim,
        tuple(config.phi_hidden),
        tuple(config.psi_hidden),
        config.reward_families,
    )
    bank = ModuleBank(shape, names, seed=config.seed)
    target_psi = copy.deepcopy(bank.psi_net).requires_grad_(False)
    optimizer = torch.optim.Adam(bank.parameters(), lr=config.learning_rate)
    generator = torch.Generator().manual_seed(config.seed + 1)
    step, history, resumed_from = 0, [], 0

    if resume and out_path is not None and _exists(out_path):
        previous = load_checkpoint(out_path)
        expected = {"activities": names, "state_dim": state_dim, "action_dim": action_dim}
        expected.update({f"config.{k}": config.to_dict()[k] for k in PretrainConfig.RESUME_FIELDS})
        expected.update({f"config.{k}": v for k, v in (extra_config or {}).items() if k in previous.config})
        if task_spec is not None and previous.task_spec is not None:
            expected["embodiment"] = task_spec.get("embodiment")
            expected["observation_dim"] = task_spec.get("observation_dim")
        check_matches(previous, expected, what="this pretraining run")
        if (
            representation is not None
            and previous.representation is not None
            and to_plain(representation) != previous.representation
        ):
            raise ValueError(
                f"checkpoint {out_path}: field 'representation' differs from the one fitted for this "
                "run (different data or seed?); start without --resume or use another --out"
            )
        if previous.training is None:
            raise ValueError(f"checkpoint {out_path}: holds no training state to resume from")
        bank.load_state_dict(previous.bank_state)
        target_psi.load_state_dict(previous.training["target_psi"])
        optimizer.load_state_dict(previous.training["optimizer"])
        generator.set_state(previous.training["generator"])
        step = resumed_from = previous.step
        history = list(previous.history)

    def snapshot(complete: bool) -> Checkpoint:
        return Checkpoint(
            shape=shape,
            activities=names,
            bank_state=bank.state_dict(),
            representation=representation,
            task_spec=task_spec,
            config={**config.to_dict(), **(extra_config or {})},
            step=step,
            complete=complete,
            history=history,
            training={
                "target_psi": target_psi.state_dict(),
                "optimizer": optimizer.state_dict(),
                "generator": generator.get_state(),
            },
        )

    progress = None
    if progress_bar is not None:
        progress = progress_bar(total=config.steps, initial=step, desc="pretrain " + ",".join(names), unit="step")
    started = time.perf_counter()
    end = config.steps if stop_after is None else min(config.steps, step + stop_after)
    try:
        while step < end:
            batch = _sample(data, config.batch_size, generator)
            loss_psi, loss_phi = losses(bank, target_psi, batch, config.gamma)
            optimizer.zero_grad(set_to_none=True)
            (loss_psi.sum() + config.reward_loss_weight * loss_phi.sum()).backward()
            optimizer.step()
            _polyak(target_psi, bank.psi_net, config.tau)
            step += 1
            if step % config.log_every == 0 or step == end:
                psi_values, phi_values = loss_psi.detach().tolist(), loss_phi.detach().tolist()
                history.append({"step": step, "loss_psi": psi_values, "loss_phi": phi_values})
                if progress is not None:
                    progress.set_postfix(L_psi=f"{np.mean(psi_values):.3g}", L_phi=f"{np.mean(phi_values):.3g}")
            if progress is not None:
                progress.update(1)
            if out_path is not None and step % config.checkpoint_every == 0 and step < config.steps:
                save_checkpoint(snapshot(complete=False), out_path)
    except KeyboardInterrupt:
        if out_path is not None:
            save_checkpoint(snapshot(complete=False), out_path)
        raise
    finally:
        if progress is not None:
            progress.close()
    if out_path is not None:
        save_checkpoint(snapshot(complete=step >= config.steps), out_path)
    bank.eval()
    return PretrainResult(
        bank=bank, step=step, history=history, seconds=time.perf_counter() - started, resumed_from=resumed_from
    )


def _exists(path) -> bool:
    import os

    return os.path.isfile(path)
