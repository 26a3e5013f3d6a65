"""What a learning agent needs to know about a task, without knowing Drake.

`diagrams.tasks` builds one of these for each simulated or real task; agents, the representation
maps f and g, and the metrics read it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

EMBODIMENTS = ("psm", "ecm")
SCORES = ("success", "fraction")
# TaskSpec.extras["grasp"]: where a jaw task keeps what the ADL grasp channel maps onto (docs/contracts.md).
GRASP_FIELDS = ("aperture_index", "held_index", "jaw_action_index", "open_aperture", "jaw_open_angle")
# TaskSpec.extras["obstacle"]: where an obstacle task keeps what the ADL obstacle channel maps onto: the first
# of three observation components holding tip - the obstacle's top centre (m), and the base centre's offset
# from the top centre (m, world), a constant of the task.
OBSTACLE_FIELDS = ("top_index", "base_offset")


@dataclass(frozen=True)
class TaskSpec:
    name: str
    embodiment: str
    observation_dim: int
    action_dim: int
    history: int
    action_low: tuple
    action_high: tuple
    observation_offset: tuple
    state_scale: float
    max_episode_steps: int
    success_threshold: float
    score: str = "success"
    control_period: float = 0.1
    image_jacobian: tuple | None = None
    extras: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.embodiment not in EMBODIMENTS:
            raise ValueError(f"TaskSpec.embodiment: expected one of {EMBODIMENTS}, got {self.embodiment!r}")
        if self.score not in SCORES:
            raise ValueError(f"TaskSpec.score: expected one of {SCORES}, got {self.score!r}")
        for key in ("context_dim", "extra_action_dim"):
            value = self.extras.get(key, 0)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ValueError(f"TaskSpec.extras[{key!r}]: expected a count >= 0, got {value!r}")
        if self.context_dim >= self.observation_dim or self.extra_action_dim >= self.action_dim:
            raise ValueError(
                f"TaskSpec.extras: context_dim {self.context_dim} / extra_action_dim "
                f"{self.extra_action_dim} leave no Z state or Z action ({self.observation_dim}, "
                f"{self.action_dim})"
            )
        if self.grasp is not None:
            self._check_grasp()
        if self.obstacle is not None:
            self._check_obstacle()
        frame_dim = self.z_observation_dim // max(self.history, 1)
        if frame_dim * self.history != self.z_observation_dim:
            raise ValueError(
                f"TaskSpec.observation_dim: {self.z_observation_dim} (without {self.context_dim} context "
                f"components) is not history ({self.history}) x frame size"
            )
        for name in ("action_low", "action_high"):
            if len(getattr(self, name)) != self.action_dim:
                raise ValueError(f"TaskSpec.{name}: expected {self.action_dim} values, got {len(getattr(self, name))}")
        if len(self.observation_offset) != self.observation_dim:
            raise ValueError(
                f"TaskSpec.observation_offset: expected {self.observation_dim} values, got {len(self.observation_offset)}"
            )
        if not self.state_scale > 0:
            raise ValueError(f"TaskSpec.state_scale: expected a positive number, got {self.state_scale}")
        if self.image_jacobian is not None and len(self.image_jacobian) != self.action_dim * 2:
            raise ValueError("TaskSpec.image_jacobian: expected a row-major 2 x action_dim matrix")

    def _check_grasp(self) -> None:
        grasp = self.grasp
        if not isinstance(grasp, dict) or sorted(grasp) != sorted(GRASP_FIELDS):
            raise ValueError(f"TaskSpec.extras['grasp']: expected a dict with the keys {GRASP_FIELDS}, got {grasp!r}")
        context = range(self.z_observation_dim, self.observation_dim)
        for key in ("aperture_index", "held_index"):
            if grasp[key] not in context:
                raise ValueError(
                    f"TaskSpec.extras['grasp'][{key!r}]: expected a context index in [{context.start}, "
                    f"{context.stop}), got {grasp[key]!r}"
                )
        z_actions = range(self.action_dim - self.extra_action_dim, self.action_dim)
        if grasp["jaw_action_index"] not in z_actions:
            raise ValueError(
                f"TaskSpec.extras['grasp']['jaw_action_index']: expected an extra action index in "
                f"[{z_actions.start}, {z_actions.stop}), got {grasp['jaw_action_index']!r}"
            )
        for key in ("open_aperture", "jaw_open_angle"):
            if not (isinstance(grasp[key], (int, float)) and np.isfinite(grasp[key]) and grasp[key] > 0):
                raise ValueError(f"TaskSpec.extras['grasp'][{key!r}]: expected a positive number, got {grasp[key]!r}")
        if self.embodiment != "psm" or self.history != 1:
            raise ValueError("TaskSpec.extras['grasp']: only a PSM task with history 1 has a grasp channel")

    def _check_obstacle(self) -> None:
        obstacle = self.obstacle
        if not isinstance(obstacle, dict) or sorted(obstacle) != sorted(OBSTACLE_FIELDS):
            raise ValueError(
                f"TaskSpec.extras['obstacle']: expected a dict with the keys {OBSTACLE_FIELDS}, got {obstacle!r}"
            )
        top = obstacle["top_index"]
        if (
            isinstance(top, bool)
            or not isinstance(top, (int, np.integer))
            or not (self.z_observation_dim <= top and top + 3 <= self.observation_dim)
        ):
            raise ValueError(
                f"TaskSpec.extras['obstacle']['top_index']: expected the first of three context components in "
                f"[{self.z_observation_dim}, {self.observation_dim}), got {top!r}"
            )
        offset = np.asarray(obstacle["base_offset"], dtype=float)
        if offset.shape != (3,) or not np.isfinite(offset).all() or not np.linalg.norm(offset) > 0:
            raise ValueError(
                f"TaskSpec.extras['obstacle']['base_offset']: expected a non-zero 3-vector (m), got "
                f"{obstacle['base_offset']!r}"
            )
        if self.embodiment != "psm" or self.history != 1 or self.grasp is not None:
            raise ValueError("TaskSpec.extras['obstacle']: only a PSM task with history 1 and no jaw has one")

    @property
    def obstacle(self) -> dict | None:
        """Where the task keeps its obstacle (tip - top centre) and the base centre's offset, or None."""
        return self.extras.get("obstacle")

    @property
    def grasp(self) -> dict | None:
        """Where the task keeps its jaw's aperture, held flag and jaw command (a jaw task), or None."""
        return self.extras.get("grasp")

    @property
    def context_dim(self) -> int:
        """Trailing observation components that are task context (obstacle, jaw, grasp), not part of Z."""
        return int(self.extras.get("context_dim", 0))

    @property
    def extra_action_dim(self) -> int:
        """Trailing action components (jaw, wrist) after the Cartesian or joint increment that Z describes."""
        return int(self.extras.get("extra_action_dim", 0))

    @property
    def z_observation_dim(self) -> int:
        return self.observation_dim - self.context_dim

    @property
    def frame_dim(self) -> int:
        """One frame of the Z part of the observation (the observation without its context)."""
        return self.z_observation_dim // self.history

    @property
    def low(self) -> np.ndarray:
        return np.asarray(self.action_low, dtype=float)

    @property
    def high(self) -> np.ndarray:
        return np.asarray(self.action_high, dtype=float)

    @property
    def offset(self) -> np.ndarray:
        return np.asarray(self.observation_offset, dtype=float)

    def image_jacobian_matrix(self) -> np.ndarray | None:
        if self.image_jacobian is None:
            return None
        return np.asarray(self.image_jacobian, dtype=float).reshape(2, self.action_dim)


# Drake-free stand-ins for a PSM reach and an ECM static task, with round illustrative scales (0.03 m, 60 px
# about the centre of a 255 px image), not the scenes' own specs (diagrams.tasks): what the benchmarks and
# the Drake-free tests build on, so their figures do not move with the scene configuration.
ILLUSTRATIVE_SPECS = {
    "psm": TaskSpec(
        name="psm-reach",
        embodiment="psm",
        observation_dim=3,
        action_dim=3,
        history=1,
        action_low=(-0.004,) * 3,
        action_high=(0.004,) * 3,
        observation_offset=(0.0,) * 3,
        state_scale=0.03,
        max_episode_steps=300,
        success_threshold=0.005,
    ),
    "ecm": TaskSpec(
        name="ecm-static",
        embodiment="ecm",
        observation_dim=6,
        action_dim=2,
        history=3,
        action_low=(-0.025,) * 2,
        action_high=(0.025,) * 2,
        observation_offset=(127.5, 127.5) * 3,
        state_scale=60.0,
        image_jacobian=(-220.0, 0.0, 0.0, 220.0),
        max_episode_steps=150,
        success_threshold=10.0,
    ),
}
