"""Baselines of the paper's comparison (§6.2): MBPO from scratch, MBPO initialised from ADL data
(MBPO+ADL, via `MBPOAgent.pretrain_on_transitions`), and offline COMBO on ADL data deployed without
adaptation. All follow the Agent interface of docs/contracts.md and learn in the space of a TaskSpec,
or in Z when a representation is given."""

from .base import BaselineAgent
from .combo import COMBOAgent, ConservativeSAC
from .config import PROFILES, COMBOConfig, DynamicsConfig, MBPOConfig, SACConfig
from .dynamics import DynamicsModel, GaussianEnsemble
from .mbpo import MBPOAgent, rollout_length
from .replay import ReplayBuffer
from .sac import SAC, TanhGaussianActor, TwinCritic
from .spaces import LearningSpace

__all__ = [
    "BaselineAgent",
    "COMBOAgent",
    "ConservativeSAC",
    "PROFILES",
    "COMBOConfig",
    "DynamicsConfig",
    "MBPOConfig",
    "SACConfig",
    "DynamicsModel",
    "GaussianEnsemble",
    "MBPOAgent",
    "rollout_length",
    "ReplayBuffer",
    "SAC",
    "TanhGaussianActor",
    "TwinCritic",
    "LearningSpace",
    "make_baseline",
]


def make_baseline(method: str, task, representation=None, profile: str = "paper", seed: int = 0):
    """'mbpo' (from scratch, no representation needed), 'mbpo+adl' and 'combo' (need the representation;
    call `pretrain_on_transitions` on the ADL transitions before deploying)."""
    if method == "mbpo":
        return MBPOAgent(task, representation, profile=profile, seed=seed)
    if method == "mbpo+adl":
        if representation is None:
            raise ValueError("representation: 'mbpo+adl' pretrains on ADL data in Z and needs the representation")
        return MBPOAgent(task, representation, profile=profile, seed=seed)
    if method == "combo":
        return COMBOAgent(task, representation, profile=profile, seed=seed)
    raise ValueError(f"method: expected 'mbpo', 'mbpo+adl' or 'combo', got {method!r}")
