"""Gymnasium environments over the task Diagrams: `dvrk/PsmReach-v0`, `dvrk/EcmStaticTrack-v0`,
`dvrk/EcmActiveTrack-v0` (registered by `import diagrams`).

Options: ``mode`` ('kinematic' | 'multibody'), ``vision`` ('analytic' | 'rendered', ECM only),
``config`` (a full task config; mode/vision override its fields when given), ``meshcat``.

* ``step(action)``: an action of the wrong shape or with NaN/Inf raises ``ValueError``; one beyond the
  per-step bound is clipped and ``info['action_clipped']`` is True.
* Observations are float32: PSM jaw tip - goal (m, world); ECM pixel centroids of the last frames,
  oldest first. Rewards: -distance (m or px).
* ``info``: ``success``, ``distance``, ``action_clipped``; PSM ``goal`` (world); ECM ``in_view``; ECM
  active at the episode's last step ``episode_score`` (fraction of successful steps).
* ``terminated`` on success when the task ends on success (PSM, ECM static); ``truncated`` at
  ``max_episode_steps``. ``reset(seed=...)`` reproduces an episode exactly.
"""
from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from diagrams.tasks import TASK_NAMES, default_config, make_task

# PSM observation bound (m): larger than any tip - goal distance in the PSM workspace.
PSM_OBSERVATION_BOUND = 1.0


class DvrkTaskEnv(gym.Env):
    """One simulated task as a gymnasium environment (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, task: str = "psm-reach", mode: str | None = None, vision: str | None = None,
                 config=None, meshcat=None, render_mode: str | None = None):
        if task not in TASK_NAMES:
            raise ValueError(f"task: expected one of {TASK_NAMES}, got {task!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: expected None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        config = default_config(task) if config is None else config
        if mode is not None:
            config = replace(config, mode=mode)
        if vision is not None:
            if task == "psm-reach":
                raise ValueError("vision: only the ECM tasks have a vision option")
            config = replace(config, vision=vision)
        if render_mode == "rgb_array":  # the ECM camera's view (it also sees the PSM task's tray)
            config = replace(config, camera=replace(config.camera, enabled=True))
        self.task_name = task
        self.render_mode = render_mode
        self.task = make_task(task, config, meshcat=meshcat)
        self.task_spec = self.task.spec
        spec = self.task.spec
        self.action_space = spaces.Box(spec.low.astype(np.float32), spec.high.astype(np.float32), dtype=np.float32)
        if spec.embodiment == "psm":
            bound = np.full(spec.observation_dim, PSM_OBSERVATION_BOUND, dtype=np.float32)
            self.observation_space = spaces.Box(-bound, bound, dtype=np.float32)
        else:
            camera = self.task.camera
            high = np.tile([camera.width - 1.0, camera.height - 1.0], spec.history).astype(np.float32)
            # A partly visible target's centroid can lie up to half a pixel outside the pixel centres.
            self.observation_space = spaces.Box(np.full_like(high, -0.5), high + np.float32(0.5), dtype=np.float32)
        self._low, self._high = spec.low, spec.high
        self._episode_over = True

    # -- gymnasium API ------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        observation, info = self.task.reset(self.np_random)
        self._episode_over = False
        info["action_clipped"] = False
        return self._observation(observation), info

    def step(self, action):
        if self._episode_over:
            raise RuntimeError("step: the episode is over (or never started); call reset() first")
        action = self._check_action(action)
        clipped = np.clip(action, self._low, self._high)
        signals = self.task.step(clipped)
        info = self.task.info_from(signals)
        info["action_clipped"] = bool(np.any(clipped != action))
        success = info["success"]
        terminated = bool(success and self.task.config.terminate_on_success)
        truncated = bool(not terminated and self.task.steps >= self.task.config.max_episode_steps)
        if terminated or truncated:
            self._episode_over = True
            if self.task_spec.score == "fraction":
                info["episode_score"] = self.task.episode_score()
        observation = self._observation(self.task.observation(signals))
        return observation, self.task.reward(signals), terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        station = self.task.station
        image = station.GetOutputPort("camera_rgb").Eval(station.GetMyContextFromRoot(self.task.context))
        return np.array(image.data[..., :3])

    # -- helpers ------------------------------------------------------------------------------------
    def _check_action(self, action) -> np.ndarray:
        try:
            array = np.asarray(action, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"action: expected {self.action_space.shape[0]} numbers, got {action!r}") from None
        if array.shape != self.action_space.shape:
            raise ValueError(f"action: expected shape {self.action_space.shape} for {self.task_name}, "
                             f"got shape {array.shape}")
        if not np.all(np.isfinite(array)):
            raise ValueError(f"action: expected finite values, got {array.tolist()}")
        return array

    def _observation(self, observation) -> np.ndarray:
        return np.asarray(observation, dtype=np.float32)


