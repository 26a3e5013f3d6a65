"""Gymnasium environments over the task Diagrams: `dvrk/PsmReach-v0`, `dvrk/EcmStaticTrack-v0`,
`dvrk/EcmActiveTrack-v0` and the harder tier (`dvrk/PsmReachAround-v0`, `dvrk/PsmGauzeRetrieve-v0`,
`dvrk/PsmNeedlePick-v0`, `dvrk/EcmReach-v0`, `dvrk/EcmMisorient-v0`, ...): every id of
diagrams.tasks.registry, registered by `import diagrams`, each with its ``max_episode_steps``.

Options: ``mode`` ('kinematic' | 'multibody'), ``vision`` ('analytic' | 'rendered', ECM tracking only),
``config`` (a full task config; mode/vision override its fields when given), ``meshcat``, ``normalize``,
``reward_scale``.

Units. By default (``normalize=True``) the env is normalised from the task's TaskSpec, the scaling the
project's baselines learn in (sf_policy.baselines.spaces):

* observation = (physical observation - observation_offset) / state_scale, about [-1, 1] at an
  episode's start (state_scale is the typical start error) and 0 at the goal; a task whose observation
  mixes units gives per-dimension scales in ``TaskSpec.extras['observation_scale']``;
* action in [-1, 1]^da, mapped affinely onto the per-step bound box [action_low, action_high];
* reward = reward_scale x physical reward / state_scale (a distance in units of the typical start error,
  times ``REWARD_SCALE`` = 10 by default: SAC's entropy coefficient starts at 1, and a reward of at most
  about 1 per step, 0.07 at the PSM's success threshold, lets the entropy bonus outweigh it for thousands of
  steps; ``reward_scale=1`` is the earlier definition; an option of the normalised env only).

The observation space is the physical one's image (PSM +-1 m -> +-14.3; ECM the image -> about +-3.2 x +-2.4; a
task's own `observation_bounds()` where it has them).

``info`` then also carries ``observation_physical`` (reset and step), ``action_physical`` (the bounded
physical action applied) and ``reward_physical``. ``normalize=False`` is the physical-unit env, exactly
as before normalisation existed (the project's agents, oracles and benchmarks use it):

* Observations are float32: PSM jaw tip - goal (m, world); ECM pixel centroids of the last frames,
  oldest first (ECM reach: scope tip - goal, m, RCM frame; ECM misorient: the misorientation, rad).
  Rewards: -distance (m, px or rad). Actions: robot units per step (m or rad).

Both:

* ``step(action)``: an action of the wrong shape or with NaN/Inf raises ``ValueError``; one beyond the
  bound ([-1, 1] normalised, the task's bound physical) is clipped and ``info['action_clipped']`` is True.
* ``info``: ``success``, ``distance`` (physical), ``action_clipped``; PSM ``goal`` (world), and for the
  harder tier ``collision`` (this step), ``contacts`` (this episode), ``failed``, ``held``; ECM
  ``in_view``; ECM active at the episode's last step ``episode_score`` (fraction of successful steps).
* ``terminated`` on success when the task ends on success (PSM, ECM static), and on a failure
  (``info['failed']``: the harder PSM tasks' tool touched a no-go volume); ``truncated`` at the
  config's ``max_episode_steps``, the step at which gym.make's TimeLimit also truncates (the registered
  value is the default config's: with another ``config`` through gym.make, pass
  ``max_episode_steps=config.max_episode_steps`` too, as `make_vector_env` does). On a step that both
  succeeds and reaches the limit the TimeLimit also sets ``truncated`` (gymnasium's rule; the bare env
  reports it terminated only). ``reset(seed=...)`` reproduces an episode exactly.
"""

from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from diagrams.tasks import task_names
from diagrams.tasks.registry import TaskEntry, as_task_entry
from dvrk_drake import smallvec
from dvrk_drake.plant import SAP_FAILURE
from sf_policy.validation import finite_array

# What Drake's contact solver says when it cannot take a step (SAP, multibody mode): the env ends the
# episode there instead of raising.
SOLVER_FAILURE = SAP_FAILURE
# The normalised env's reward gain (module docstring; measured in docs/results.md, "SB3 with its defaults").
REWARD_SCALE = 10.0
# PSM observation bound (m): larger than any tip - goal distance in the PSM workspace.
PSM_OBSERVATION_BOUND = 1.0


def checked_reward_scale(value) -> float:
    """`value` as a reward gain, or ValueError naming `reward_scale` and the range expected."""
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not (np.isfinite(value) and 1e-3 <= value <= 1e3)
    ):
        raise ValueError(f"reward_scale: expected a number in [0.001, 1000], got {value!r}")
    return float(value)


class Normalization:
    """The affine maps between a TaskSpec's physical units and the normalised env's. Observations divide by
    state_scale, or per dimension by ``spec.extras['observation_scale']`` where a task's observation mixes
    units (a flag or an aperture beside distances); rewards by state_scale, times `reward_scale`."""

    def __init__(self, spec, reward_scale: float = 1.0):
        self.offset = spec.offset
        self.scale = float(spec.state_scale)
        self.reward_scale = checked_reward_scale(reward_scale)
        per_dimension = spec.extras.get("observation_scale")
        if per_dimension is None:
            self.observation_scale = np.full(spec.observation_dim, self.scale)
        else:
            self.observation_scale = np.asarray(per_dimension, dtype=float)
            if self.observation_scale.shape != (spec.observation_dim,) or not np.all(self.observation_scale > 0):
                raise ValueError(
                    f"TaskSpec.extras['observation_scale'] of {spec.name!r}: expected "
                    f"{spec.observation_dim} positive numbers, got {per_dimension!r}"
                )
        self.low, self.high = spec.low, spec.high
        self._span = self.high - self.low

    def observation(self, physical) -> np.ndarray:
        return ((np.asarray(physical, dtype=float) - self.offset) / self.observation_scale).astype(np.float32)

    def action(self, unit) -> np.ndarray:
        """Physical action of a unit action in [-1, 1] (clipped to the bound against rounding)."""
        physical = self.low + (np.asarray(unit, dtype=float) + 1.0) * 0.5 * self._span
        return smallvec.clip(physical, self.low, self.high)

    def unit_action(self, physical) -> np.ndarray:
        """The unit action in [-1, 1] whose physical image is `physical` (the inverse of `action`)."""
        unit = 2.0 * (np.asarray(physical, dtype=float) - self.low) / self._span - 1.0
        return np.clip(unit, -1.0, 1.0).astype(np.float32)

    def reward(self, physical: float) -> float:
        return self.reward_scale * float(physical) / self.scale


class DvrkTaskEnv(gym.Env):
    """One simulated task as a gymnasium environment (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        task: str | TaskEntry = "psm-reach",
        mode: str | None = None,
        vision: str | None = None,
        config=None,
        meshcat=None,
        render_mode: str | None = None,
        normalize: bool = True,
        reward_scale: float | None = None,
    ):
        if not isinstance(task, TaskEntry) and task not in task_names():
            raise ValueError(f"task: expected one of {task_names()}, got {task!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode: expected None or one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        if not isinstance(normalize, (bool, np.bool_)):
            raise ValueError(f"normalize: expected True or False, got {normalize!r}")
        # A name (the gym id's kwargs) is looked up here, once: everything below (and the wrappers) reads this entry.
        self.task_entry = as_task_entry(task)
        config = self.task_entry.default_config() if config is None else config
        if mode is not None:
            config = replace(config, mode=mode)
        if vision is not None:
            if not self.task_entry.vision:
                raise ValueError(
                    f"vision: task {self.task_entry.name!r} has no vision option (only the ECM tracking tasks have one)"
                )
            config = replace(config, vision=vision)
        if render_mode == "rgb_array":  # the ECM camera's view (it also sees the PSM task's tray)
            config = replace(config, camera=replace(config.camera, enabled=True))
        self.task_name = self.task_entry.name
        self.render_mode = render_mode
        self.task = self.task_entry.build(config, meshcat)
        self.task_spec = self.task.spec
        spec = self.task.spec
        # Physical spaces; the normalised ones are their images under Normalization.
        self.physical_action_space = spaces.Box(
            spec.low.astype(np.float32), spec.high.astype(np.float32), dtype=np.float32
        )
        bounds = self.task.observation_bounds()
        if bounds is not None:
            low, high = (np.asarray(b, dtype=np.float32) for b in bounds)
            self.physical_observation_space = spaces.Box(low, high, dtype=np.float32)
        elif spec.embodiment == "psm":
            bound = np.full(spec.observation_dim, PSM_OBSERVATION_BOUND, dtype=np.float32)
            self.physical_observation_space = spaces.Box(-bound, bound, dtype=np.float32)
        else:
            camera = self.task.camera
            high = np.tile([camera.width - 1.0, camera.height - 1.0], spec.history).astype(np.float32)
            # A partly visible target's centroid can lie up to half a pixel outside the pixel centres.
            self.physical_observation_space = spaces.Box(
                np.full_like(high, -0.5), high + np.float32(0.5), dtype=np.float32
            )
        self.normalize = bool(normalize)
        if not self.normalize and reward_scale is not None:
            raise ValueError(f"reward_scale: the physical env (normalize=False) has none, got {reward_scale!r}")
        reward_scale = REWARD_SCALE if reward_scale is None else reward_scale
        self.normalization = Normalization(spec, reward_scale) if self.normalize else None
        if self.normalize:
            physical = self.physical_observation_space
            self.observation_space = spaces.Box(
                self.normalization.observation(physical.low),
                self.normalization.observation(physical.high),
                dtype=np.float32,
            )
            self.action_space = spaces.Box(-1.0, 1.0, shape=(spec.action_dim,), dtype=np.float32)
        else:
            self.observation_space = self.physical_observation_space
            self.action_space = self.physical_action_space
        # The clip bound in float64: the spec's own numbers when physical (not their float32 rounding).
        self._low, self._high = (
            (-np.ones(spec.action_dim), np.ones(spec.action_dim)) if self.normalize else (spec.low, spec.high)
        )
        self._episode_over = True
        self._closed = False

    # -- gymnasium API ------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if self._closed:
            raise RuntimeError("reset: the env is closed; make a new one")
        super().reset(seed=seed)
        observation, info = self.task.reset(self.np_random)
        self._episode_over = False
        info["action_clipped"] = False
        observation = self._observation(observation, info)
        self._last_step = (observation, None, info)
        return observation, info

    def step(self, action):
        pending = self.begin_step(action)
        try:
            self.task.advance()
        except RuntimeError as error:
            if SOLVER_FAILURE not in str(error):
                raise
            return self._unsimulated_step(pending, error)
        return self.finish_step(pending)

    def _unsimulated_step(self, pending, error):
        """A step the plant's solver could not take (multibody contact): the episode ends there, truncated and
        unsuccessful, with the caller's last observation and reward and the solver's reason in
        info['solver_failure']; the next reset restores a clean state."""
        action, clipped, physical_action = pending
        observation, reward, last_info = self._last_step
        self._episode_over = True
        info = {
            "success": False,
            "failed": False,
            "solver_failure": str(error).strip().splitlines()[0][:300],
            "action_clipped": clipped.tolist() != action.tolist(),
        }
        if self.task_spec.score == "fraction":
            info["episode_score"] = self.task.episode_score()
        physical_reward = 0.0 if reward is None else float(reward)
        if self.normalize:
            info["observation_physical"] = last_info.get("observation_physical")
            info["action_physical"] = physical_action
            info["reward_physical"] = physical_reward
            return observation, self.normalization.reward(physical_reward), False, True, info
        return observation, physical_reward, False, True, info

    def begin_step(self, action):
        """The first half of step(): check and bound `action` and apply it to the task; what finish_step needs.
        A vector env that steps several envs in one diagram advances them all between the two halves."""
        if self._closed:
            raise RuntimeError("step: the env is closed; make a new one")
        if self._episode_over:
            raise RuntimeError("step: the episode is over (or never started); call reset() first")
        action = self._check_action(action)
        clipped = smallvec.clip(action, self._low, self._high)
        physical_action = self.normalization.action(clipped) if self.normalize else clipped
        self.task.apply(physical_action)
        return action, clipped, physical_action

    def finish_step(self, pending):
        """The second half of step(), once the task has advanced one control period."""
        action, clipped, physical_action = pending
        signals = self.task.finish_step()
        info = self.task.info_from(signals)
        info["action_clipped"] = clipped.tolist() != action.tolist()  # finite: any(clipped != action)
        success = info["success"]
        # A failure (info['failed'], e.g. touching a no-go volume) ends the episode like a success does.
        terminated = bool((success and self.task.config.terminate_on_success) or info.get("failed", False))
        truncated = bool(not terminated and self.task.steps >= self.task.config.max_episode_steps)
        if terminated or truncated:
            self._episode_over = True
            if self.task_spec.score == "fraction":
                info["episode_score"] = self.task.episode_score()
        observation = self._observation(self.task.observation(signals), info)
        reward = self.task.reward(signals)
        self._last_step = (observation, reward, info)
        if self.normalize:
            info["action_physical"] = physical_action
            info["reward_physical"] = reward
            reward = self.normalization.reward(reward)
        return observation, reward, terminated, truncated, info

    def close(self):
        # A closed env refuses to step: its simulator may be released, and a stale step would look valid.
        self._closed = True
        super().close()

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        station = self.task.station
        image = station.GetOutputPort("camera_rgb").Eval(station.GetMyContextFromRoot(self.task.context))
        return np.array(image.data[..., :3])

    # -- helpers ------------------------------------------------------------------------------------
    def _check_action(self, action) -> np.ndarray:
        try:  # strings, booleans and complex numbers are refused, not converted
            return finite_array("action", action, self.action_space.shape)
        except ValueError as error:
            raise ValueError(f"{error} ({self.task_name}: {self.action_space.shape[0]} real numbers)") from None

    def _observation(self, observation, info: dict) -> np.ndarray:
        physical = np.asarray(observation, dtype=np.float32)
        if not self.normalize:
            return physical
        info["observation_physical"] = physical
        return self.normalization.observation(observation)
