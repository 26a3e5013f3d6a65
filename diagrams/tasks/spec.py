"""`task_spec(name, config)`: what an agent needs to know about a task (sf_policy.task_spec.TaskSpec).

Each task's spec function (registered in diagrams.tasks.registry) builds it; `task_spec` looks it up."""

from __future__ import annotations

import numpy as np

from diagrams.tasks.config import EcmTrackConfig, PsmReachConfig
from dvrk_drake import kinematics
from dvrk_drake.camera import CameraModel
from dvrk_drake.plant import PlantConfig
from sf_policy.task_spec import TaskSpec

# Finite-difference step for the image Jacobian (rad).
_JACOBIAN_STEP = 1e-4


def ecm_camera_pose(ecm_q, camera: CameraModel, plant_config: PlantConfig | None = None) -> np.ndarray:
    """World pose (4x4) of the ECM camera for joints ecm_q, from the kinematics and the ECM mount."""
    plant_config = plant_config or PlantConfig()
    X_W_rcm = plant_config.ecm_mount.transform("PlantConfig.ecm_mount").GetAsMatrix4()
    return X_W_rcm @ kinematics.ecm_forward(np.asarray(ecm_q, dtype=float)) @ camera.X_ecmtip_camera.GetAsMatrix4()


def target_plane_z(plant_config: PlantConfig | None = None) -> float:
    """Height (world z, m) of the cube centre resting on the table."""
    plant_config = plant_config or PlantConfig()
    scene = plant_config.scene
    return float(scene.table_top_xyz[2]) + 0.5 * float(scene.cube_size)


def image_jacobian(config: EcmTrackConfig, plant_config: PlantConfig | None = None) -> np.ndarray:
    """d(pixel)/d(yaw, pitch) (2x2) of a fixed target seen at the image centre, at the start ECM pose.

    Central finite differences of the camera-model projection through the ECM kinematics.
    """
    camera = CameraModel(config.camera)
    q0 = np.asarray(config.start_ecm_q, dtype=float)
    X0 = ecm_camera_pose(q0, camera, plant_config)
    p_target = camera.back_project_to_plane(camera.image_centre, X0, target_plane_z(plant_config))
    jacobian = np.zeros((2, 2))
    for j in range(2):
        dq = np.zeros(4)
        dq[j] = _JACOBIAN_STEP
        plus = camera.project(p_target, ecm_camera_pose(q0 + dq, camera, plant_config))
        minus = camera.project(p_target, ecm_camera_pose(q0 - dq, camera, plant_config))
        jacobian[:, j] = (plus - minus) / (2.0 * _JACOBIAN_STEP)
    return jacobian


def task_spec(name: str, config=None) -> TaskSpec:
    """TaskSpec of registered task `name` under `config` (default: its registered default config)."""
    from diagrams.tasks.registry import get_task

    return get_task(name).task_spec(config)


def psm_spec(name: str, config, context_dim: int = 0, extra_action_bounds: tuple = (), extras=None) -> TaskSpec:
    """A PSM task's TaskSpec: observation = jaw tip - goal (m, world) then `context_dim` context components;
    action = the 3-D tip increment (m, world, within config.step_bound) then one component per
    (low, high) of `extra_action_bounds` (jaw, wrist). extras["context_dim"] / ["extra_action_dim"] say
    how many trailing components a representation of the tip error must ignore."""
    bound = float(config.step_bound)
    low = (-bound,) * 3 + tuple(float(lo) for lo, _ in extra_action_bounds)
    high = (bound,) * 3 + tuple(float(hi) for _, hi in extra_action_bounds)
    observation_dim = 3 + int(context_dim)
    info = {
        "frame": "world",
        "observation": "jaw tip - goal (m)",
        "context_dim": int(context_dim),
        "extra_action_dim": len(extra_action_bounds),
    }
    info.update(extras or {})
    return TaskSpec(
        name=name,
        embodiment="psm",
        observation_dim=observation_dim,
        action_dim=len(low),
        history=1,
        action_low=low,
        action_high=high,
        observation_offset=(0.0,) * observation_dim,
        state_scale=float(config.state_scale),
        max_episode_steps=int(config.max_episode_steps),
        success_threshold=float(config.success_threshold),
        score="success",
        control_period=float(config.control_period),
        image_jacobian=None,
        extras=info,
    )


def psm_reach_spec(name: str, config: PsmReachConfig) -> TaskSpec:
    return psm_spec(name, config)


def ecm_track_spec(name: str, config: EcmTrackConfig) -> TaskSpec:
    camera = CameraModel(config.camera)
    bound = float(config.step_bound)
    history = int(config.history)
    return TaskSpec(
        name=name,
        embodiment="ecm",
        observation_dim=2 * history,
        action_dim=2,
        history=history,
        action_low=(-bound,) * 2,
        action_high=(bound,) * 2,
        observation_offset=tuple(float(v) for v in np.tile(camera.image_centre, history)),
        state_scale=float(config.state_scale),
        max_episode_steps=int(config.max_episode_steps),
        success_threshold=float(config.success_threshold),
        score="fraction" if config.moving else "success",
        control_period=float(config.control_period),
        image_jacobian=tuple(float(v) for v in image_jacobian(config).reshape(-1)),
        extras={
            "image_size": (camera.width, camera.height),
            "vision": config.vision,
            "observation": "target pixel centroid (u right, v down), oldest frame first",
        },
    )
