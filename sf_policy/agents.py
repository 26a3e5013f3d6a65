"""Agents (contract in docs/contracts.md) and the SF-GPI agent (Algorithm 1, stages 2–3).

`SFGPIAgent` acts by GPI over pretrained skill modules (eq. 10) and adapts online only the reward
weights w_Surg by recursive least squares on (φ(s, a), r) (eq. 9). Two regression layouts:

* 'per-module' (default): w_k is regressed on module k's own cumulant φ_k alone, so that
  Q_k = ψ_kᵀ w_k estimates the surgical value of module k's policy — the quantity GPI maximises
  (eq. 4). K regressions of dimension d, run together.
* 'joint' (eq. 9 read literally): one regression of r on the concatenation [φ_1, …, φ_K] ∈ R^{Kd};
  w_k is block k of the answer and Q_k = ψ_kᵀ w_k.

The surgical reward is unknown (the paper's Challenge 2): by default w_Surg starts at zero under a weak
Gaussian prior (`reward_prior='none'`), so the first decisions are uninformed and everything the agent
knows of the task it regresses from the task's own (s, a, r). The labelled `known-reward` variant
(`reward_prior='pretrained'`) starts instead from the weights of the pretrained `goal-distance` family,
a reward equal to the surgical one, under a strong prior (joint: w_k / K, so the sum predicts it). A probe
of what the modules' ψ carries (`regress=False`): w_Surg fixed at one pretrained family's weights
(`reward_family`), no regression, i.e. GPI zero-shot on an ADL reward. Optional extras: softmax attention
over modules trained on the episode returns (`composition='attention'` uses it to score actions), and TD fine-tuning of ψ on the
task's replay buffer (SARSA target with the next executed action, φ frozen).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np
import torch

from sf_policy.adaptation import ModuleAttention, RecursiveLeastSquares
from sf_policy.gpi import STUDENT_PRECISIONS, GPIConfig, GPISelector, gpi_select, sample_candidates
from sf_policy.networks import ModuleBank
from sf_policy.threads import pin_native_threads
from sf_policy.validation import finite_array

REGRESSIONS = ("per-module", "joint")
REWARD_PRIORS = ("none", "pretrained")


# fit_reward_weights' held-out check: every HELD_OUT_EVERY-th transition left out of a second fit, and the
# candidates its own action is ranked among.
HELD_OUT_EVERY = 5
RANKING_CANDIDATES = 256


class Agent:
    """Base class: what a task runner calls. Subclasses implement `act` and usually `observe`."""

    def reset(self, seed: int | None = None) -> None:
        """Start of an episode."""

    def act(self, observation: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def observe(self, observation, action, reward, next_observation, terminated, truncated) -> None:
        """One environment transition."""

    def end_episode(self) -> dict:
        return {}


@dataclass(frozen=True)
class SFGPIConfig:
    gpi: GPIConfig = field(default_factory=GPIConfig)
    regression: str = "per-module"
    # Where w_Surg starts: 'none' = zero (the surgical reward is unknown); 'pretrained' = the pretrained
    # goal-distance weights (the known-reward variant; needs modules trained with that family).
    reward_prior: str = "none"
    reward_family: str = "goal-distance"  # the pretrained family 'pretrained' starts from
    regress: bool = True  # False: w_Surg stays at its start (needs reward_prior 'pretrained')
    # RLS prior strength λ around the starting weights (P₀ = I/λ): weak around zero. The known-reward variant
    # uses 10 (a weakly pretrained bank drifted from its weights with 1; docs/decisions.md).
    ridge: float = 1.0
    forgetting: float = 1.0  # RLS forgetting factor (1 = none)
    attention_learning_rate: float = 0.05
    finetune_psi: bool = False
    finetune_batch: int = 128
    finetune_every: int = 1  # gradient steps happen every this many environment steps
    finetune_learning_rate: float = 3e-4
    buffer_capacity: int = 100_000
    gamma: float = 0.99
    tau: float = 0.005
    # Task rewards are multiplied by this before regression; None = 1/TaskSpec.state_scale, which puts a
    # reward −distance (m or px) into the units of the ADL reward −‖s'‖ in Z that w_k was fitted on.
    reward_scale: float | None = None
    threads: int = 1  # decisions are small; one thread avoids contention with the simulator

    def __post_init__(self):
        if self.regression not in REGRESSIONS:
            raise ValueError(f"SFGPIConfig.regression: expected one of {REGRESSIONS}, got {self.regression!r}")
        if self.reward_prior not in REWARD_PRIORS:
            raise ValueError(f"SFGPIConfig.reward_prior: expected one of {REWARD_PRIORS}, got {self.reward_prior!r}")
        if not self.regress and self.reward_prior != "pretrained":
            raise ValueError("SFGPIConfig.regress: False needs reward_prior 'pretrained' (w_Surg would stay zero)")
        if not self.ridge > 0:
            raise ValueError(f"SFGPIConfig.ridge: expected a positive number, got {self.ridge}")
        if not 0 < self.forgetting <= 1:
            raise ValueError(f"SFGPIConfig.forgetting: expected a value in (0, 1], got {self.forgetting}")
        for name in ("finetune_batch", "finetune_every", "buffer_capacity", "threads"):
            if getattr(self, name) <= 0:
                raise ValueError(f"SFGPIConfig.{name}: expected a positive integer, got {getattr(self, name)}")
        if self.finetune_psi and self.gpi.precision in STUDENT_PRECISIONS:
            raise ValueError(
                f"SFGPIConfig.finetune_psi: ψ fine-tuning would leave the distilled ψ of precision "
                f"{self.gpi.precision!r} stale; use another precision or no fine-tuning"
            )


class ReplayBuffer:
    """Ring buffer of Z transitions (s, a, r, s', a', done), float32."""

    def __init__(self, state_dim: int, action_dim: int, capacity: int):
        self.capacity = int(capacity)
        self.arrays = {
            "state": np.zeros((capacity, state_dim), np.float32),
            "action": np.zeros((capacity, action_dim), np.float32),
            "reward": np.zeros(capacity, np.float32),
            "next_state": np.zeros((capacity, state_dim), np.float32),
            "next_action": np.zeros((capacity, action_dim), np.float32),
            "done": np.zeros(capacity, np.float32),
        }
        self.size = 0
        self.cursor = 0

    def add(self, **row) -> None:
        for key, array in self.arrays.items():
            array[self.cursor] = row[key]
        self.cursor = (self.cursor + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, rng: np.random.Generator, count: int) -> dict:
        index = rng.integers(0, self.size, size=count)
        return {key: torch.from_numpy(array[index]) for key, array in self.arrays.items()}


class SFGPIAgent(Agent):
    """GPI over pretrained modules with online reward regression.

    source: a `ModuleBank`, a `sf_policy.checkpoint.Checkpoint`, or a checkpoint path.
    representation: f and g (`state_to_z`, `action_to_z`); taken from the checkpoint when None.
    student: the distilled ψ that precisions 'student' and 'distilled' need (`sf_policy.distill`): a `PsiStudent`
    or the path of a student file; when None, the file beside the checkpoint (`student_path`) is loaded. A student
    of other modules is refused (`load_student`).
    """

    def __init__(
        self,
        source,
        representation=None,
        task_spec=None,
        config: SFGPIConfig | None = None,
        seed: int = 0,
        student=None,
    ):
        from sf_policy.checkpoint import Checkpoint, load_checkpoint

        self.config = config or SFGPIConfig()
        checkpoint = (
            load_checkpoint(source) if isinstance(source, (str, bytes)) or hasattr(source, "__fspath__") else source
        )
        if isinstance(checkpoint, Checkpoint):
            if task_spec is not None and checkpoint.embodiment not in (None, task_spec.embodiment):
                raise ValueError(
                    f"checkpoint {checkpoint.path}: field 'embodiment' is {checkpoint.embodiment!r} "
                    f"in the checkpoint but {task_spec.embodiment!r} in the task"
                )
            bank = checkpoint.bank()
            representation = representation if representation is not None else checkpoint.make_representation()
            task_spec = task_spec if task_spec is not None else checkpoint.make_task_spec()
        elif isinstance(checkpoint, ModuleBank):
            bank = checkpoint
        else:
            raise ValueError(
                f"source: expected a ModuleBank, a Checkpoint or a checkpoint path, got {type(source).__name__}"
            )
        if representation is None or task_spec is None:
            raise ValueError("SFGPIAgent: a representation and a task_spec are needed when source is a ModuleBank")
        z_state = np.asarray(representation.state_to_z(task_spec.offset)).reshape(-1)
        z_action = np.asarray(representation.action_to_z(np.zeros(task_spec.action_dim))).reshape(-1)
        for field_name, have, want in (
            ("state_dim", bank.shape.state_dim, z_state.size),
            ("action_dim", bank.shape.action_dim, z_action.size),
        ):
            if have != want:
                raise ValueError(
                    f"SFGPIAgent: field {field_name!r} is {have} in the modules but the representation "
                    f"gives {want} for task {task_spec.name!r}"
                )
        self.bank = copy.deepcopy(bank).eval()
        self.student = None
        if self.config.gpi.precision in STUDENT_PRECISIONS:
            from sf_policy.distill import load_student, student_path

            if student is None or isinstance(student, (str, bytes)) or hasattr(student, "__fspath__"):
                where = student
                if where is None:
                    if not isinstance(checkpoint, Checkpoint) or checkpoint.path is None:
                        raise ValueError(
                            f"SFGPIAgent: precision {self.config.gpi.precision!r} needs a distilled ψ: give `student` "
                            "(a PsiStudent or a file) when the modules are not loaded from a checkpoint file"
                        )
                    where = student_path(checkpoint.path)
                student = load_student(where, self.bank)
            self.student = student
        # The fast decision pass (GPIConfig.precision: 'mixed' screens in bfloat16, re-scores in float32; 'student'
        # and 'distilled' use the distilled ψ).
        self.selector = GPISelector(self.bank, self.config.gpi.precision, self.config.gpi.rescore, self.student)
        self.representation = representation
        self.task_spec = task_spec
        self.reward_scale = (
            (1.0 / task_spec.state_scale) if self.config.reward_scale is None else float(self.config.reward_scale)
        )
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        pin_native_threads(self.config.threads)

        k, d = self.bank.count, self.bank.shape.feature_dim
        pretrained = self._starting_weights()
        if self.config.regression == "per-module":
            self.rls = RecursiveLeastSquares(
                d, count=k, l2=self.config.ridge, forgetting=self.config.forgetting, prior=pretrained
            )
        else:
            self.rls = RecursiveLeastSquares(
                k * d,
                count=1,
                l2=self.config.ridge,
                forgetting=self.config.forgetting,
                prior=(pretrained / k).reshape(1, -1),
            )
        self.attention = ModuleAttention(k, learning_rate=self.config.attention_learning_rate, gamma=self.config.gamma)
        self.buffer = ReplayBuffer(self.bank.shape.state_dim, self.bank.shape.action_dim, self.config.buffer_capacity)
        self._optimizer = None
        self._target_psi = None
        self.reward_fixed = False  # set by fit_reward_weights: w_Surg no longer regressed online
        self.last_activations = np.full(k, 1.0 / k)
        self.last_module = -1
        self.total_steps = 0
        self.episodes = 0
        self._reset_episode()

    # ----------------------------------------------------------------------------------- helpers
    @property
    def module_names(self) -> list:
        return list(self.bank.names)

    @property
    def weights(self) -> np.ndarray:
        """w_Surg as (K, d): row k weights module k's SF."""
        return self.rls.weights.reshape(self.bank.count, self.bank.shape.feature_dim).copy()

    def _starting_weights(self) -> np.ndarray:
        """(K, d) w_Surg before any task data (see the module docstring)."""
        shape = self.bank.shape
        if self.config.reward_prior == "none":
            return np.zeros((self.bank.count, shape.feature_dim))
        wanted = self.config.reward_family
        if wanted not in shape.rewards:
            hint = "; pretrain them with the known-reward recipe" if wanted == "goal-distance" else ""
            raise ValueError(
                f"SFGPIConfig.reward_family: the modules were trained on the reward families {shape.rewards}, "
                f"not {wanted!r}{hint}"
            )
        family = shape.rewards.index(wanted)
        return self.bank.reward_weights.detach()[:, family].numpy().astype(float)

    def _reset_episode(self) -> None:
        self.previous_action = None
        self._pending = None  # transition waiting for its next action (SARSA target)
        self._episode_values, self._episode_rewards, self._episode_activations = [], [], []
        self._episode_bootstrap = None

    def _state_z(self, observation) -> np.ndarray:
        return np.asarray(self.representation.state_to_z(observation), dtype=np.float32).reshape(-1)

    def _action_z(self, action) -> np.ndarray:
        return np.asarray(self.representation.action_to_z(action), dtype=np.float32).reshape(
            -1, self.bank.shape.action_dim
        )

    def _decide(self, state_z: np.ndarray):
        spec, gpi = self.task_spec, self.config.gpi
        candidates = sample_candidates(
            self.rng, spec.low, spec.high, gpi.candidates, self.previous_action, gpi.local_fraction, gpi.local_std
        )
        decision = self.selector.select(
            state_z, self._action_z(candidates), self.weights, gpi.composition, self.attention.weights
        )
        return np.clip(candidates[decision.index], spec.low, spec.high), decision

    def _module_values(self, state_z, action_z):
        with torch.inference_mode():
            phi, psi = self.bank.features(
                torch.from_numpy(state_z).reshape(1, -1), torch.from_numpy(action_z).reshape(1, -1)
            )
        phi, psi = phi[:, 0].numpy().astype(float), psi[:, 0].numpy().astype(float)
        return phi, np.einsum("kd,kd->k", psi, self.weights)

    def _regress_reward(self, phi: np.ndarray, scaled_reward: float) -> None:
        """One RLS step of w_Surg on φ (K, d) of one transition and its scaled reward, in the config's layout."""
        if self.config.regression == "per-module":
            self.rls.update(phi, np.full(self.bank.count, scaled_reward))
        else:
            self.rls.update(phi.reshape(1, -1), [scaled_reward])

    def fit_reward_weights(self, observations, actions, rewards) -> dict:
        """Regress w_Surg on given task transitions (N observations, N actions, N rewards) with the agent's own
        regression (its reward scale, layout, ridge and start), then keep it fixed: `observe` stops
        regressing. For probes that give the agent w fitted on privileged data (an oracle's episodes).

        Returns the fit's size, `r2`: R² per regression on the transitions it was fitted on (1: φ·w expresses
        the reward there), and, from a second fit that leaves every `HELD_OUT_EVERY`-th transition out,
        `r2_held_out` on those left out and `ranking`: how ψ·w (GPI's score) ranks each left-out transition's
        own action (the oracle's, for the probes) among `RANKING_CANDIDATES` sampled candidates (`percentile`:
        the mean fraction of candidates scored below it; `top`: how often none scores above it). The weights
        kept are the fit on all transitions."""
        spec = self.task_spec
        observations = finite_array("observations", observations)
        actions = finite_array("actions", actions)
        rewards = finite_array("rewards", rewards).reshape(-1)
        count = len(rewards)
        if (
            count < 1
            or observations.shape != (count, spec.observation_dim)
            or actions.shape != (count, spec.action_dim)
        ):
            raise ValueError(
                f"fit_reward_weights: expected N >= 1 transitions as observations (N, {spec.observation_dim}), "
                f"actions (N, {spec.action_dim}) and rewards (N,), got {observations.shape}, {actions.shape} "
                f"and {rewards.shape}"
            )
        states_z = np.stack([self._state_z(o) for o in observations])
        actions_z = self._action_z(actions)
        with torch.inference_mode():
            phi = self.bank.phi(torch.from_numpy(states_z), torch.from_numpy(actions_z)).numpy().astype(float)
        scaled = rewards * self.reward_scale
        report = {"transitions": count}
        held = np.arange(count) % HELD_OUT_EVERY == HELD_OUT_EVERY - 1
        if held.any() and (~held).any():
            before = copy.deepcopy(self.rls)
            for i in np.flatnonzero(~held):
                self._regress_reward(phi[:, i], scaled[i])
            report["held_out_transitions"] = int(held.sum())
            report["r2_held_out"] = self._r2(phi[:, held], scaled[held])
            report["ranking"] = self._rank_own_actions(states_z[held], actions_z[held])
            self.rls = before
        for i in range(count):
            self._regress_reward(phi[:, i], scaled[i])
        self.reward_fixed = True
        return {**report, "r2": self._r2(phi, scaled)}

    def _r2(self, phi: np.ndarray, scaled: np.ndarray) -> list:
        """R² per regression of φ·w (K, N, d) against the scaled rewards (N,)."""
        predictions = np.einsum("knd,kd->kn", phi, self.weights)  # (K, N)
        if self.config.regression != "per-module":
            predictions = predictions.sum(axis=0, keepdims=True)
        total = float(np.sum((scaled - scaled.mean()) ** 2))
        residual = np.sum((predictions - scaled) ** 2, axis=1)
        r2 = (1.0 - residual / total) if total > 0 else np.where(residual == 0, 1.0, 0.0)
        return [float(v) for v in r2]

    def _rank_own_actions(self, states_z: np.ndarray, actions_z: np.ndarray) -> dict:
        """Where GPI's score puts each state's own action among sampled candidates (see fit_reward_weights)."""
        spec, rng = self.task_spec, np.random.default_rng(0)
        percentiles, tops = [], []
        for state_z, own in zip(states_z, actions_z):
            candidates = sample_candidates(rng, spec.low, spec.high, RANKING_CANDIDATES)
            batch = np.concatenate([own[None], self._action_z(candidates)]).astype(np.float32)
            scores = gpi_select(self.bank, state_z, batch, self.weights).values.max(axis=0)
            percentiles.append(float(np.mean(scores[1:] < scores[0])))
            tops.append(bool(scores[0] >= scores[1:].max()))
        return {"percentile": float(np.mean(percentiles)), "top": float(np.mean(tops)), "states": len(tops)}

    # ------------------------------------------------------------------------------ the contract
    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(int(seed))
        if self._pending is not None:
            self._flush_pending(None)
        self._reset_episode()

    def act(self, observation) -> np.ndarray:
        observation = finite_array("observation", observation, (self.task_spec.observation_dim,))
        state_z = self._state_z(observation)
        action, decision = self._decide(state_z)
        if self._pending is not None:
            self._flush_pending(self._action_z(action)[0])
        self.previous_action = action
        self.last_activations = decision.activations
        self.last_module = decision.module
        self._episode_activations.append(decision.activations)
        return action

    def observe(self, observation, action, reward, next_observation, terminated, truncated) -> None:
        # Validate everything before touching any state.
        spec = self.task_spec
        observation = finite_array("observation", observation, (spec.observation_dim,))
        next_observation = finite_array("next_observation", next_observation, (spec.observation_dim,))
        action = finite_array("action", action, (spec.action_dim,))
        reward = float(finite_array("reward", reward, ())) * self.reward_scale
        state_z, next_z = self._state_z(observation), self._state_z(next_observation)
        action_z = self._action_z(action)[0]

        phi, values = self._module_values(state_z, action_z)
        if self.config.regress and not self.reward_fixed:
            self._regress_reward(phi, reward)
        self._episode_values.append(values)
        self._episode_rewards.append(reward)
        self.total_steps += 1

        row = {
            "state": state_z,
            "action": action_z,
            "reward": reward,
            "next_state": next_z,
            "done": float(bool(terminated)),
        }
        if terminated:
            self.buffer.add(next_action=np.zeros_like(action_z), **row)
        else:
            self._pending = row
        if truncated and not terminated:
            next_action, _ = self._decide(next_z)
            self._episode_bootstrap = self._module_values(next_z, self._action_z(next_action)[0])[1]
        if self.config.finetune_psi and self.buffer.size > 0 and self.total_steps % self.config.finetune_every == 0:
            self.finetune_step()

    def end_episode(self) -> dict:
        if self._pending is not None:
            self._flush_pending(None)
        attention_error = self.attention.update(
            np.array(self._episode_values).reshape(-1, self.bank.count),
            np.array(self._episode_rewards),
            self._episode_bootstrap,
        )
        self.episodes += 1
        stats = {
            "steps": len(self._episode_rewards),
            "return": float(np.sum(self._episode_rewards)) if self._episode_rewards else 0.0,
            "attention": dict(zip(self.module_names, self.attention.weights.round(4).tolist())),
            "mean_activations": dict(
                zip(
                    self.module_names,
                    (np.mean(self._episode_activations, axis=0) if self._episode_activations else self.last_activations)
                    .round(4)
                    .tolist(),
                )
            ),
            "attention_return_mse": attention_error,
            "weight_norms": dict(zip(self.module_names, np.linalg.norm(self.weights, axis=1).round(4).tolist())),
        }
        self._reset_episode()
        return stats

    # ----------------------------------------------------------------------- optional ψ fine-tuning
    def _flush_pending(self, next_action_z) -> None:
        row = self._pending
        self._pending = None
        if next_action_z is None:
            next_action_z, _ = self._decide(row["next_state"])
            next_action_z = self._action_z(next_action_z)[0]
        self.buffer.add(next_action=next_action_z, **row)

    def finetune_step(self) -> float:
        """One TD step on ψ of every module from the replay buffer (φ and w frozen). Returns the loss."""
        from sf_policy.pretrain import _polyak

        if self.buffer.size == 0:
            raise ValueError("finetune_step: the replay buffer is empty")
        if self._optimizer is None:
            self._target_psi = copy.deepcopy(self.bank.psi_net).requires_grad_(False)
            self._optimizer = torch.optim.Adam(self.bank.psi_net.parameters(), lr=self.config.finetune_learning_rate)
        batch = self.buffer.sample(self.rng, self.config.finetune_batch)
        inputs = torch.cat([batch["state"], batch["action"]], dim=-1)
        with torch.no_grad():
            phi = self.bank.phi_net(inputs)
            next_psi = self._target_psi(torch.cat([batch["next_state"], batch["next_action"]], dim=-1))
            target = phi + self.config.gamma * (1.0 - batch["done"]).reshape(1, -1, 1) * next_psi
        loss = ((target - self.bank.psi_net(inputs)) ** 2).sum(-1).mean()
        self._optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self._optimizer.step()
        _polyak(self._target_psi, self.bank.psi_net, self.config.tau)
        self.selector.refresh()
        return float(loss.detach())


class GreedyZAgent(Agent):
    """Control `greedy-z`: no network and no data. Samples the same candidates as SF-GPI and takes the one
    whose step brings the newest Z frame closest to the origin (argmin ‖s + a‖ in Z, the goal of every paper
    task; on a grasp task the position part only, the jaw being whatever the chosen candidate carries). It
    shows what a one-step rule that already knows the goal achieves without any learning."""

    def __init__(self, representation, task_spec, gpi: GPIConfig | None = None, seed: int = 0):
        self.representation = representation
        self.task_spec = task_spec
        self.gpi = gpi or GPIConfig()
        self.rng = np.random.default_rng(int(seed))
        self.previous_action = None

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(int(seed))
        self.previous_action = None

    def act(self, observation) -> np.ndarray:
        spec = self.task_spec
        observation = finite_array("observation", observation, (spec.observation_dim,))
        representation = self.representation
        newest = np.asarray(representation.newest_goal_offset(representation.state_to_z(observation))).reshape(-1)
        candidates = sample_candidates(
            self.rng,
            spec.low,
            spec.high,
            self.gpi.candidates,
            self.previous_action,
            self.gpi.local_fraction,
            self.gpi.local_std,
        )
        steps = np.asarray(representation.action_to_z(candidates)).reshape(len(candidates), -1)
        moved = newest + steps[:, : representation.position_dim]
        action = np.clip(candidates[int(np.argmin(np.linalg.norm(moved, axis=1)))], spec.low, spec.high)
        self.previous_action = action
        return action
