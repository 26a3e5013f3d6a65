"""The ECM camera: a pinhole model (numpy) and its Drake RgbdSensor on the scope tip.

Conventions (one everywhere in the project):

* Camera frame C is Drake/OpenCV: +Cx right in the image, +Cy down, +Cz out of the lens.
* Pixel coordinates (u right, v down) put the *centre* of pixel (column i, row j) at (i, j), as OpenCV
  image moments do. ``CameraModel.K`` is in these coordinates, with the optical axis at the true image
  centre ``((width - 1) / 2, (height - 1) / 2)`` = (319.5, 239.5) at 640x480, the centre used for rewards.
  Drake's VTK renderer puts the principal point of ``CameraInfo`` in corner coordinates (pixel i spans
  [i, i + 1]; measured: rendered mask centroids sit 0.5 px below K-projections made with cx = (w - 1) / 2),
  so the sensor gets ``CameraInfo(w, h, fx, fy, w / 2, h / 2)`` and both describe the same image.
* The camera sits on the ECM tool-tip frame (DH frame 4 times the straight-scope tooltip) at
  ``X_ecmtip_camera = Rz(pi)``: the dVRK/ISI camera convention (x left, y up) rotated into Drake's.
  Unverified on hardware (docs/sources.md, dVRK kinematics); confirm by camera registration.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    LightParameter,
    MakeRenderEngineVtk,
    RenderCameraCore,
    RenderEngineVtkParams,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from dvrk_drake.validation import Range, check_fields


@dataclass
class CameraConfig:
    """The simulated ECM camera. Defaults: 640x480, vertical field of view 60 deg (SurRoL's)."""

    enabled: bool = False  # the station adds the RgbdSensor only when True (rendering costs)
    width: int = 640
    height: int = 480
    fov_y: float = np.pi / 3.0  # rad; SurRoL's 60 deg (docs/sources.md)
    near: float = 0.01  # m, clipping
    far: float = 10.0  # m, clipping
    renderer_name: str = "ecm_camera_vtk"
    # Camera pose in the ECM tool-tip frame, roll-pitch-yaw (rad) and translation (m): Rz(pi), unverified.
    tip_camera_rpy: list[float] = field(default_factory=lambda: [0.0, 0.0, np.pi])
    tip_camera_xyz: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

    def validate(self) -> None:
        check_fields(self, "CameraConfig", CAMERA_RANGES)
        if not self.near < self.far:
            raise ValueError(f"CameraConfig.near/far: expected 0 < near < far, got near={self.near}, far={self.far}")
        for name in ("tip_camera_rpy", "tip_camera_xyz"):
            if len(getattr(self, name)) != 3:
                raise ValueError(f"CameraConfig.{name}: expected 3 finite numbers, got {getattr(self, name)!r}")


# What a camera of the ECM can be: an image a renderer draws in reasonable memory (8K at most), a lens,
# clipping planes around a surgical scene, a mount on the scope tip.
CAMERA_RANGES = {
    "width": Range(2, 8192, "px", integer=True),
    "height": Range(2, 8192, "px", integer=True),
    "fov_y": Range(0.01, 3.1, "rad"),
    "near": Range(1e-4, 1.0, "m"),
    "far": Range(1e-3, 100.0, "m"),
    "tip_camera_rpy": Range(-2 * np.pi, 2 * np.pi, "rad"),
    "tip_camera_xyz": Range(-0.5, 0.5, "m"),
}


class CameraModel:
    """Pinhole model of the ECM camera; the analytic counterpart of the rendered RgbdSensor."""

    def __init__(self, config: CameraConfig | None = None):
        self.config = config or CameraConfig()
        self.config.validate()
        self.width = int(self.config.width)
        self.height = int(self.config.height)
        focal = 0.5 * self.height / np.tan(0.5 * float(self.config.fov_y))
        # Renderer intrinsics (corner coordinates), and K in pixel-centre coordinates (module docstring).
        self.camera_info = CameraInfo(self.width, self.height, focal, focal, self.width / 2.0, self.height / 2.0)
        self.K = np.array(
            [[focal, 0.0, (self.width - 1) / 2.0], [0.0, focal, (self.height - 1) / 2.0], [0.0, 0.0, 1.0]]
        )
        self.X_ecmtip_camera = RigidTransform(
            RollPitchYaw(*self.config.tip_camera_rpy), np.asarray(self.config.tip_camera_xyz, dtype=float)
        )

    @property
    def image_centre(self) -> np.ndarray:
        """(u, v) of the optical centre in pixel-centre coordinates, ((w - 1) / 2, (h - 1) / 2)."""
        return np.array([self.K[0, 2], self.K[1, 2]])

    @staticmethod
    def _as_matrix(X) -> np.ndarray:
        if isinstance(X, RigidTransform):
            return X.GetAsMatrix4()
        X = np.asarray(X, dtype=float)
        if X.shape != (4, 4):
            raise ValueError(f"X_W_camera: expected a RigidTransform or a 4x4 matrix, got shape {X.shape}")
        return X

    def points_in_camera(self, p_W, X_W_camera) -> np.ndarray:
        """Points (..., 3) in world -> the same points in the camera frame (..., 3)."""
        p_W = np.asarray(p_W, dtype=float)
        if p_W.shape[-1:] != (3,):
            raise ValueError(f"p_W: expected shape (..., 3), got {p_W.shape}")
        X = self._as_matrix(X_W_camera)
        R, p = X[:3, :3], X[:3, 3]
        return (p_W - p) @ R  # R^T (p_W - p), row-vector form

    def project_camera_points(self, p_C) -> np.ndarray:
        """Camera-frame points (..., 3) -> pixels (..., 2). Points at or behind z = 0 give non-finite pixels."""
        p_C = np.asarray(p_C, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.K[0, 0] * p_C[..., 0] / p_C[..., 2] + self.K[0, 2]
            v = self.K[1, 1] * p_C[..., 1] / p_C[..., 2] + self.K[1, 2]
        behind = p_C[..., 2] <= 0.0
        u = np.where(behind, np.nan, u)
        v = np.where(behind, np.nan, v)
        return np.stack([u, v], axis=-1)

    def project(self, p_W, X_W_camera) -> np.ndarray:
        """World points (..., 3) -> pixels (u right, v down) (..., 2); NaN for points behind the camera."""
        return self.project_camera_points(self.points_in_camera(p_W, X_W_camera))

    def back_project_to_plane(self, uv, X_W_camera, plane_z: float) -> np.ndarray:
        """Pixels (..., 2) -> world points (..., 3) where their rays meet the plane z = plane_z."""
        uv = np.asarray(uv, dtype=float)
        if uv.shape[-1:] != (2,):
            raise ValueError(f"uv: expected shape (..., 2), got {uv.shape}")
        X = self._as_matrix(X_W_camera)
        rays_C = np.stack(
            [
                (uv[..., 0] - self.K[0, 2]) / self.K[0, 0],
                (uv[..., 1] - self.K[1, 2]) / self.K[1, 1],
                np.ones(uv.shape[:-1]),
            ],
            axis=-1,
        )
        rays_W = rays_C @ X[:3, :3].T
        if np.any(np.abs(rays_W[..., 2]) < 1e-12):
            raise ValueError("uv: a pixel ray is parallel to the plane")
        scale = (plane_z - X[2, 3]) / rays_W[..., 2]
        if np.any(scale <= 0):
            raise ValueError(f"plane_z: the plane z = {plane_z} is behind the camera for some pixels")
        return X[:3, 3] + scale[..., None] * rays_W

    def X_W_camera(self, X_W_ecmtip) -> RigidTransform:
        """Camera pose in world from the ECM tool-tip pose in world."""
        if not isinstance(X_W_ecmtip, RigidTransform):
            X_W_ecmtip = RigidTransform(np.asarray(X_W_ecmtip, dtype=float))
        return X_W_ecmtip @ self.X_ecmtip_camera

    def render_cameras(self) -> tuple[ColorRenderCamera, DepthRenderCamera]:
        # The camera body B coincides with the sensor frame S (X_BS = identity); X_PB carries the mount.
        core = RenderCameraCore(
            self.config.renderer_name,
            self.camera_info,
            ClippingRange(self.config.near, self.config.far),
            RigidTransform(),
        )
        return (
            ColorRenderCamera(core, show_window=False),
            DepthRenderCamera(core, DepthRange(self.config.near * 1.0001, self.config.far * 0.9999)),
        )


def add_ecm_camera(builder, plant, scene_graph, ecm_tip_body, config: CameraConfig | None = None) -> RgbdSensor:
    """Add an RgbdSensor fixed to ``ecm_tip_body`` (the ECM tool-tip body of ``plant``) and a headless VTK
    renderer to ``scene_graph`` (if it has none of that name). Connects the geometry query; returns the sensor.

    The tip body's frame must be the dVRK tool-tip frame (DH frame 4 times the straight-scope tooltip), so
    that the rendered view matches ``CameraModel`` with ``dvrk_drake.kinematics.ecm_forward``.
    """
    model = CameraModel(config)
    if not scene_graph.HasRenderer(model.config.renderer_name):
        # Empty backend = EGL on Linux: renders headless with Mesa (docs/sources.md, Drake). A point light at
        # the lens lights every face the camera sees (the default directional headlight leaves faces near the
        # image border black, which colour segmentation cannot see); a dim overhead light adds shading.
        lights = [
            LightParameter(type="point", frame="camera", position=[0.0, 0.0, 0.0], intensity=0.9),
            LightParameter(type="directional", frame="world", direction=[0.0, 0.0, -1.0], intensity=0.3),
        ]
        scene_graph.AddRenderer(model.config.renderer_name, MakeRenderEngineVtk(RenderEngineVtkParams(lights=lights)))
    color, depth = model.render_cameras()
    sensor = RgbdSensor(
        parent_id=plant.GetBodyFrameIdOrThrow(ecm_tip_body.index()),
        X_PB=model.X_ecmtip_camera,
        color_camera=color,
        depth_camera=depth,
    )
    sensor.set_name("ecm_camera")
    builder.AddSystem(sensor)
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    return sensor
