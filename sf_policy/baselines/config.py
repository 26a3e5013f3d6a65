"""Typed configuration of the baselines (MBPO, MBPO+ADL, COMBO); every default lives here.

Two profiles: ``paper`` follows Table 3 of the paper and, where Table 3 is silent, the cited public
implementations (docs/sources.md); ``quick`` keeps the same networks and algorithms but cuts the compute
(fewer SAC updates per step, smaller and shorter model rollouts, fewer model-training epochs) so that
the ``compare --profile quick`` run of 3 tasks x 4 methods fits a few minutes on a 2-core CPU.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

PROFILES = ("paper", "quick")


def _check_profile(profile: str) -> None:
    if profile not in PROFILES:
        raise ValueError(f"profile: expected one of {PROFILES}, got {profile!r}")


@dataclass(frozen=True)
class SACConfig:
    """Soft actor-critic (tanh-squashed Gaussian actor, twin Q critics, automatic entropy)."""

    actor_hidden: tuple = (256, 256)  # Table 3
    critic_hidden: tuple = (256, 256)  # Table 3
    actor_lr: float = 3e-4  # Table 3 lists 1e-5 for COMBO only; 3e-4 is the SAC default
    critic_lr: float = 3e-4  # Table 3 (Q-net lr)
    alpha_lr: float = 3e-4
    initial_alpha: float = 0.2  # mbrl-lib's SAC alpha
    target_entropy: float | None = None  # None: -action_dim (the SAC default)
    auto_entropy: bool = True  # Table 3: entropy "auto"
    gamma: float = 0.99  # Table 3
    tau: float = 0.005  # Table 3
    batch_size: int = 128  # Table 3
    log_std_min: float = -20.0  # Table 3
    log_std_max: float = 2.0  # Table 3
    clip_grad_norm: float | None = 10.0  # Table 3 (MBPO column)

    def __post_init__(self):
        for name in ("actor_lr", "critic_lr", "alpha_lr", "initial_alpha", "tau", "batch_size"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SACConfig.{name}: expected a positive number, got {getattr(self, name)}")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"SACConfig.gamma: expected a value in [0, 1), got {self.gamma}")
        if not self.log_std_min < self.log_std_max:
            raise ValueError("SACConfig.log_std_min: expected a value below log_std_max")
        if self.clip_grad_norm is not None and not self.clip_grad_norm > 0:
            raise ValueError(f"SACConfig.clip_grad_norm: expected None or a positive number, got {self.clip_grad_norm}")


@dataclass(frozen=True)
class DynamicsConfig:
    """Probabilistic ensemble predicting (next_state - state, reward) as diagonal Gaussians."""

    ensemble_size: int = 7  # Table 3
    elites: int = 5  # jannerm/mbpo, mbrl-lib
    hidden: int = 200  # Table 3
    layers: int = 4  # jannerm/mbpo constructor.py, Table 3 COMBO backbone [200]*4
    lr: float = 1e-2  # Table 3; held stable by clip_grad_norm (see the report / tests)
    weight_decays: tuple = (2.5e-5, 5e-5, 7.5e-5, 7.5e-5, 1e-4)  # jannerm/mbpo, one per linear layer
    batch_size: int = 128  # Table 3 batch size
    holdout_ratio: float = 0.2  # jannerm/mbpo
    max_holdout: int = 5000
    patience: int = 5  # mbrl-lib: epochs without >1% holdout improvement
    max_epochs: int = 200  # cap on one training call
    clip_grad_norm: float | None = 10.0  # Table 3 (MBPO column)
    min_samples: int = 200  # no model is fitted on fewer real transitions
    max_samples: int | None = None  # fit on a random subset of at most this many (None: all)

    def __post_init__(self):
        if self.ensemble_size < 1 or not 1 <= self.elites <= self.ensemble_size:
            raise ValueError(
                f"DynamicsConfig.elites: expected 1..ensemble_size ({self.ensemble_size}), got {self.elites}"
            )
        if len(self.weight_decays) != self.layers + 1:
            raise ValueError(f"DynamicsConfig.weight_decays: expected {self.layers + 1} values (one per linear layer)")
        if not 0.0 < self.holdout_ratio < 1.0:
            raise ValueError(f"DynamicsConfig.holdout_ratio: expected a value in (0, 1), got {self.holdout_ratio}")
        for name in ("hidden", "layers", "lr", "batch_size", "max_epochs", "patience", "min_samples"):
            if not getattr(self, name) > 0:
                raise ValueError(f"DynamicsConfig.{name}: expected a positive number, got {getattr(self, name)}")
        if self.max_samples is not None and self.max_samples < 2:
            raise ValueError(f"DynamicsConfig.max_samples: expected None or at least 2, got {self.max_samples}")


# the quick profile's cut to model fitting: at most 2000 samples, 30 epochs, patience 3 per fit (warm
# refits stop after about 10 epochs). Cutting epochs to 5 left the model useless and MBPO learning
# nothing on a point-mass check, so the cut is on data and epochs, not on fitting to convergence.
QUICK_DYNAMICS_CHANGES = dict(max_epochs=30, patience=3, max_samples=2000)
QUICK_DYNAMICS = DynamicsConfig(**QUICK_DYNAMICS_CHANGES)


@dataclass(frozen=True)
class MBPOConfig:
    """MBPO (Janner et al. 2019); defaults of the paper profile from jannerm/mbpo hopper + Table 3."""

    sac: SACConfig = field(default_factory=SACConfig)
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    updates_per_step: float = 20  # G; a fraction means one update every 1/G real steps
    model_train_freq: int = 250  # real steps between model fits (and rollouts)
    rollout_batch_size: int = 100_000  # branched rollouts started per model fit
    rollout_schedule: tuple = (20, 150, 1, 15)  # (epoch_min, epoch_max, k_min, k_max), linear in epoch
    epoch_length: int = 1000  # real steps per MBPO "epoch" (drives the schedule)
    model_retain_epochs: int = 1
    real_ratio: float = 0.05
    init_exploration_steps: int = 5000  # mbrl-lib; uniform random actions from scratch (skipped once pretrained)
    min_steps_before_updates: int = 128  # SAC updates start once the real buffer holds a batch
    real_buffer_capacity: int = 1_000_000
    pretrain_bc_steps: int = 5000  # MBPO+ADL: behaviour-cloning steps for the actor (own choice)
    pretrain_bc_lr: float = 3e-4

    def __post_init__(self):
        if len(self.rollout_schedule) != 4:
            raise ValueError("MBPOConfig.rollout_schedule: expected (epoch_min, epoch_max, k_min, k_max)")
        e_min, e_max, k_min, k_max = self.rollout_schedule
        if not (e_min < e_max and 1 <= k_min <= k_max):
            raise ValueError(
                f"MBPOConfig.rollout_schedule: expected e_min < e_max and 1 <= k_min <= k_max, "
                f"got {self.rollout_schedule}"
            )
        if not 0.0 <= self.real_ratio <= 1.0:
            raise ValueError(f"MBPOConfig.real_ratio: expected a value in [0, 1], got {self.real_ratio}")
        for name in (
            "updates_per_step",
            "model_train_freq",
            "rollout_batch_size",
            "epoch_length",
            "model_retain_epochs",
            "min_steps_before_updates",
            "real_buffer_capacity",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"MBPOConfig.{name}: expected a positive number, got {getattr(self, name)}")
        if self.init_exploration_steps < 0 or self.pretrain_bc_steps < 0:
            raise ValueError("MBPOConfig.init_exploration_steps / pretrain_bc_steps: expected non-negative integers")

    @property
    def max_rollout_length(self) -> int:
        return int(self.rollout_schedule[3])

    @property
    def model_buffer_capacity(self) -> int:
        # As MBPO sizes it: retain_epochs * k * rollout_batch * epoch_length / model_train_freq
        per_epoch = self.epoch_length // self.model_train_freq
        return max(1, self.model_retain_epochs * self.max_rollout_length * self.rollout_batch_size * max(per_epoch, 1))

    @classmethod
    def for_profile(cls, profile: str = "paper", **overrides) -> "MBPOConfig":
        _check_profile(profile)
        if profile == "paper":
            return cls(**overrides)
        # The random warm-up stays at the public implementations' 5000 steps: it costs no compute here
        # (nothing is trained during it), and shortening it would change MBPO's sample complexity, not its cost.
        quick = dict(
            updates_per_step=1,
            model_train_freq=500,
            rollout_batch_size=1000,
            rollout_schedule=(20, 150, 1, 1),
            dynamics=QUICK_DYNAMICS,
            pretrain_bc_steps=300,
        )
        quick.update(overrides)
        return cls(**quick)


@dataclass(frozen=True)
class COMBOConfig:
    """COMBO (Yu et al. 2021) trained offline on ADL data in Z; defaults from Table 3 + OfflineRL-Kit."""

    sac: SACConfig = field(default_factory=lambda: SACConfig(actor_lr=1e-5, alpha_lr=1e-4, clip_grad_norm=None))
    dynamics: DynamicsConfig = field(default_factory=lambda: DynamicsConfig(clip_grad_norm=10.0))
    conservative_weight: float = 5.0  # beta, OfflineRL-Kit cql_weight
    temperature: float = 1.0  # OfflineRL-Kit
    action_samples: int = 10  # repeated actions in the conservative term (OfflineRL-Kit, as the rest)
    real_ratio: float = 0.5
    rollout_length: int = 5
    rollout_batch_size: int = 50_000
    rollout_freq: int = 1000  # gradient steps between model rollouts
    model_retain_rollouts: int = 5  # the model buffer keeps this many rollout rounds
    offline_steps: int = 100_000  # own choice: a tenth of OfflineRL-Kit's 1000 x 1000, CPU-sized

    def __post_init__(self):
        if self.conservative_weight < 0:
            raise ValueError(f"COMBOConfig.conservative_weight: expected >= 0, got {self.conservative_weight}")
        if not 0.0 < self.real_ratio <= 1.0 or round(self.sac.batch_size * self.real_ratio) < 1:
            raise ValueError(
                f"COMBOConfig.real_ratio: expected a value in (0, 1] that leaves at least one dataset "
                f"row per batch (the conservative term needs them), got {self.real_ratio}"
            )
        for name in (
            "temperature",
            "action_samples",
            "rollout_length",
            "rollout_batch_size",
            "rollout_freq",
            "model_retain_rollouts",
            "offline_steps",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"COMBOConfig.{name}: expected a positive number, got {getattr(self, name)}")

    @property
    def model_buffer_capacity(self) -> int:
        return self.model_retain_rollouts * self.rollout_length * self.rollout_batch_size

    @classmethod
    def for_profile(cls, profile: str = "paper", **overrides) -> "COMBOConfig":
        _check_profile(profile)
        if profile == "paper":
            return cls(**overrides)
        quick = dict(
            offline_steps=400,
            rollout_length=1,
            rollout_batch_size=1000,
            rollout_freq=200,
            action_samples=4,
            dynamics=replace(cls().dynamics, **QUICK_DYNAMICS_CHANGES),
        )
        quick.update(overrides)
        return cls(**quick)
