"""The policies a real run can use: scripted oracles on the observation alone, or an SF-GPI agent from a
pretrained checkpoint."""

from __future__ import annotations

import pathlib

import numpy as np

from diagrams.real.config import PolicyOptions
from sf_policy.agents import Agent


class ReachOracle(Agent):
    """a = clip(-gain * observation): the observation is tip - goal, so this steps straight at the goal."""

    def __init__(self, spec, gain: float = 1.0):
        self.spec, self.gain = spec, float(gain)

    def act(self, observation):
        return np.clip(-self.gain * np.asarray(observation, float), self.spec.low, self.spec.high)


class ImageServoOracle(Agent):
    """Image-based visual servoing on the observed centroid: a = clip(-gain * J^-1 (s_t - c))."""

    def __init__(self, spec, image_jacobian, image_centre, gain: float = 1.0):
        self.spec, self.gain = spec, float(gain)
        self.inverse_jacobian = np.linalg.inv(np.asarray(image_jacobian, float))
        self.centre = np.asarray(image_centre, float)

    def act(self, observation):
        current = np.asarray(observation, float)[-2:]
        return np.clip(-self.gain * (self.inverse_jacobian @ (current - self.centre)), self.spec.low, self.spec.high)


def make_policy(options: PolicyOptions, task, seed: int, base_dir=None) -> Agent:
    """The configured policy for a built real task."""
    options.validate()
    if options.kind == "oracle":
        if task.spec.embodiment == "psm":
            return ReachOracle(task.spec, options.gain)
        return ImageServoOracle(task.spec, task.image_jacobian, task.camera.image_centre, options.gain)
    from sf_policy.agents import SFGPIAgent

    return SFGPIAgent(resolve_checkpoint(options, base_dir), task_spec=task.spec, seed=seed)


def resolve_checkpoint(options: PolicyOptions, base_dir=None) -> str | None:
    """The sf-gpi checkpoint's path (relative paths: to ``base_dir``), checked to exist; None for the oracle."""
    if options.kind != "sf-gpi":
        return None
    path = pathlib.Path(options.checkpoint)
    if base_dir is not None and not path.is_absolute():
        path = pathlib.Path(base_dir) / path
    if not path.is_file():
        raise ValueError(f"policy.checkpoint: no checkpoint file at {path}")
    return str(path)
