"""Where the ECM sees its target: pixel centroid from the rendered image (OpenCV) or from the camera model.

Definition shared by both modes, so that they agree (within 1 px when the target is fully visible):

* The centroid is the **area centroid of the target's visible silhouette**, in pixel-centre coordinates
  (u right, v down; see ``dvrk_drake.camera``). Rendered: image moments m10/m00, m01/m00 of the colour
  mask. Analytic: the silhouette of a box under perspective is the convex hull of its 8 projected corners;
  that polygon is clipped to the image rectangle and its area centroid taken (``cv2.moments`` of the polygon).
  Occlusion by other objects is not modelled by the analytic mode.
* ``in_view`` is 1 when at least ``VisionConfig.min_visible_pixels`` of the target are visible, else 0.
* Out of view, the centroid is a defined fallback: the projection of the target centre clamped to the image
  rectangle [0, w-1] x [0, h-1] (for a centre behind the camera, the clamped point in the direction of its
  camera-frame x, y). The rendered system takes this from its optional ``fallback_centroid`` input (the
  tasks connect the analytic system there); unconnected, it reports the image centre with ``in_view`` 0.

Both systems output ``centroid`` = (u, v, in_view).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.sensors import ImageRgba8U

from dvrk_drake import kinematics
from dvrk_drake.camera import CameraModel
from dvrk_drake.leaf_system import NoWitnessLeafSystem
from dvrk_drake.validation import Range, check_fields

# Corners of the unit cube [-1/2, 1/2]^3, scaled by the target's size.
_UNIT_CUBE_CORNERS = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])


# Colours and OpenCV's hue units (0..179, a window of 1 to 89 either side), and an area an 8K image can hold.
VISION_RANGES = {
    "target_rgb": Range(0, 255, integer=True),
    "hue_tolerance": Range(1, 89, integer=True),
    "min_saturation": Range(0, 255, integer=True),
    "min_value": Range(0, 255, integer=True),
    "min_visible_pixels": Range(1.0, 8192.0 * 8192.0, "px"),
}


@dataclass
class VisionConfig:
    """Colour segmentation of the target. Default target colour: SurRoL's cube RGB (230, 25, 75)."""

    target_rgb: list[int] = field(default_factory=lambda: [230, 25, 75])
    hue_tolerance: int = 8  # OpenCV hue units (2 deg each) either side of the target's hue
    min_saturation: int = 100  # 0..255; rejects grey/white/pale objects
    min_value: int = 12  # 0..255; the darkest shaded faces of the cube stay above this
    min_visible_pixels: float = 20.0  # area (px) below which the target counts as out of view

    def validate(self) -> None:
        if len(self.target_rgb) != 3:
            raise ValueError(f"VisionConfig.target_rgb: expected 3 values in 0..255, got {self.target_rgb!r}")
        check_fields(self, "VisionConfig", VISION_RANGES)

    def target_hue(self) -> int:
        pixel = np.array([[self.target_rgb]], dtype=np.uint8)
        return int(cv2.cvtColor(pixel, cv2.COLOR_RGB2HSV)[0, 0, 0])


def segment_target(rgb: np.ndarray, config: VisionConfig) -> np.ndarray:
    """Binary mask (H, W) uint8 {0, 1} of pixels whose colour matches the target (hue window, wraps at 180)."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] not in (3, 4) or rgb.dtype != np.uint8:
        raise ValueError(f"rgb: expected an (H, W, 3|4) uint8 image, got {rgb.shape} {rgb.dtype}")
    hsv = cv2.cvtColor(np.ascontiguousarray(rgb[..., :3]), cv2.COLOR_RGB2HSV)
    hue = config.target_hue()
    low, high = hue - config.hue_tolerance, hue + config.hue_tolerance
    s_v_low, s_v_high = (config.min_saturation, config.min_value), (255, 255)
    mask = cv2.inRange(hsv, (max(low, 0), *s_v_low), (min(high, 179), *s_v_high))
    if low < 0:
        mask |= cv2.inRange(hsv, (180 + low, *s_v_low), (179, *s_v_high))
    if high > 179:
        mask |= cv2.inRange(hsv, (0, *s_v_low), (high - 180, *s_v_high))
    return (mask > 0).astype(np.uint8)


def mask_centroid(mask: np.ndarray) -> tuple[np.ndarray, float]:
    """Area centroid (u, v) of a binary mask by image moments, and its area in pixels ((nan, nan), 0 if empty)."""
    moments = cv2.moments(mask, binaryImage=True)
    if moments["m00"] <= 0:
        return np.array([np.nan, np.nan]), 0.0
    return np.array([moments["m10"] / moments["m00"], moments["m01"] / moments["m00"]]), float(moments["m00"])


def clamped_projection(camera: CameraModel, p_C: np.ndarray) -> np.ndarray:
    """The out-of-view fallback: projection of a camera-frame point, clamped to the image rectangle."""
    centre = camera.image_centre
    if p_C[2] > 1e-9:
        uv = camera.project_camera_points(p_C)
    else:  # behind the camera: push far out in the point's image-plane direction
        direction = np.array([p_C[0] * camera.K[0, 0], p_C[1] * camera.K[1, 1]])
        norm = np.linalg.norm(direction)
        uv = centre + (direction / norm * 1e6 if norm > 0 else np.array([0.0, 1e6]))
    return np.clip(uv, [0.0, 0.0], [camera.width - 1.0, camera.height - 1.0])


def box_silhouette_centroid(camera: CameraModel, X_W_camera, X_W_target, size, min_visible_pixels: float = 20.0):
    """Analytic centroid of a box target: ((u, v), in_view, visible_area_px). See the module docstring."""
    size = np.broadcast_to(np.asarray(size, dtype=float), (3,))
    X_W_C = CameraModel._as_matrix(X_W_camera)
    X_W_T = CameraModel._as_matrix(X_W_target)
    R_C_W = X_W_C[:3, :3].T
    R_C_T = R_C_W @ X_W_T[:3, :3]
    p_C_T = R_C_W @ (X_W_T[:3, 3] - X_W_C[:3, 3])
    return _silhouette_centroid(camera, R_C_T, p_C_T, _UNIT_CUBE_CORNERS * size, min_visible_pixels)


def _silhouette_centroid(camera: CameraModel, R_C_T, p_C_T, corners_T, min_visible_pixels):
    """box_silhouette_centroid for the target pose in the camera frame and its corners in its own frame."""
    corners_C = corners_T @ R_C_T.T + p_C_T
    if corners_C[:, 2].min() <= camera.config.near:
        # Some corner is behind the near plane: treat as out of view (the tasks keep the target well in front).
        return clamped_projection(camera, p_C_T), False, 0.0
    K = camera.K
    uv = np.empty((8, 2), dtype=np.float32)
    uv[:, 0] = K[0, 0] * corners_C[:, 0] / corners_C[:, 2] + K[0, 2]
    uv[:, 1] = K[1, 1] * corners_C[:, 1] / corners_C[:, 2] + K[1, 2]
    hull = cv2.convexHull(uv)
    # Pixel (i, j) covers [i - 1/2, i + 1/2] x [j - 1/2, j + 1/2]: the image's area extends half a pixel out.
    lo, hi_u, hi_v = -0.5, camera.width - 0.5, camera.height - 0.5
    if uv[:, 0].min() < lo or uv[:, 1].min() < lo or uv[:, 0].max() > hi_u or uv[:, 1].max() > hi_v:
        rectangle = np.array([[lo, lo], [hi_u, lo], [hi_u, hi_v], [lo, hi_v]], dtype=np.float32)
        area, hull = cv2.intersectConvexConvex(hull, rectangle)
        if hull is None or area < min_visible_pixels:
            return clamped_projection(camera, p_C_T), False, float(max(area, 0.0))
    moments = cv2.moments(hull)
    if moments["m00"] < min_visible_pixels:
        return clamped_projection(camera, p_C_T), False, float(moments["m00"])
    return np.array([moments["m10"] / moments["m00"], moments["m01"] / moments["m00"]]), True, float(moments["m00"])


class AnalyticTargetVision(NoWitnessLeafSystem):
    """Centroid of a box target through the camera model (fast; no rendering).

    Inputs: ``ecm_position_measured`` (4: yaw, pitch, insertion, roll), ``target_pose`` (4: x, y, z, yaw in world).
    Output: ``centroid`` (3: u, v, in_view). The camera pose is X_W_ecm_rcm * ecm_forward(q) * X_ecmtip_camera.
    """

    def __init__(
        self, camera: CameraModel, X_W_ecm_rcm: RigidTransform, target_size, config: VisionConfig | None = None
    ):
        super().__init__()
        self.camera = camera
        self.config = config or VisionConfig()
        self.config.validate()
        self.target_size = np.broadcast_to(np.asarray(target_size, dtype=float), (3,)).copy()
        if np.any(self.target_size <= 0):
            raise ValueError(f"target_size: expected positive size(s) in m, got {target_size!r}")
        self._X_W_rcm = (
            X_W_ecm_rcm.GetAsMatrix4() if isinstance(X_W_ecm_rcm, RigidTransform) else np.asarray(X_W_ecm_rcm)
        )
        self._X_tip_cam = camera.X_ecmtip_camera.GetAsMatrix4()
        self._corners = _UNIT_CUBE_CORNERS * self.target_size
        self._memo_key, self._memo_pose = None, None
        self._centroid_key, self._centroid = None, None
        self._q = self.DeclareVectorInputPort("ecm_position_measured", 4)
        self._pose = self.DeclareVectorInputPort("target_pose", 4)
        self.DeclareVectorOutputPort(
            "centroid", 3, self._calc_centroid, prerequisites_of_calc={self._q.ticket(), self._pose.ticket()}
        )

    def X_W_camera(self, ecm_q) -> np.ndarray:
        q = np.asarray(ecm_q, dtype=float)
        key = q.tobytes()
        # One-entry memo of a pure function of q: the same joints are looked at several times per step.
        if key != self._memo_key:
            self._memo_pose = self._X_W_rcm @ kinematics.ecm_forward(q) @ self._X_tip_cam
            self._memo_key = key
        return self._memo_pose

    def centroid_for(self, ecm_q, target_pose4) -> np.ndarray:
        pose = np.asarray(target_pose4, dtype=float)
        key = (np.asarray(ecm_q, dtype=float).tobytes(), pose.tobytes())
        # One-entry memo (a pure function): a task reads the step's final centroid at the step's end and
        # again at the next tick, where a state update has invalidated Drake's cache but not the inputs.
        if key != self._centroid_key:
            self._centroid = self._compute_centroid(ecm_q, pose)
            self._centroid_key = key
        return self._centroid.copy()

    def _compute_centroid(self, ecm_q, pose) -> np.ndarray:
        X_W_C = self.X_W_camera(ecm_q)
        c, s = np.cos(pose[3]), np.sin(pose[3])
        R_C_W = X_W_C[:3, :3].T
        R_C_T = R_C_W @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        p_C_T = R_C_W @ (pose[:3] - X_W_C[:3, 3])
        uv, in_view, _ = _silhouette_centroid(self.camera, R_C_T, p_C_T, self._corners, self.config.min_visible_pixels)
        return np.array([uv[0], uv[1], 1.0 if in_view else 0.0])

    def _calc_centroid(self, context, output):
        output.SetFromVector(self.centroid_for(self._q.Eval(context), self._pose.Eval(context)))


class RenderedTargetVision(NoWitnessLeafSystem):
    """Centroid of the target in a rendered colour image by colour segmentation and image moments (OpenCV).

    Inputs: ``color_image`` (ImageRgba8U), optional ``fallback_centroid`` (>= 2: u, v used when the target
    is not seen). Output: ``centroid`` (3: u, v, in_view).
    """

    def __init__(self, width: int, height: int, config: VisionConfig | None = None):
        super().__init__()
        self.config = config or VisionConfig()
        self.config.validate()
        self.width, self.height = int(width), int(height)
        self._image = self.DeclareAbstractInputPort(
            "color_image", AbstractValue.Make(ImageRgba8U(self.width, self.height))
        )
        self._fallback = self.DeclareVectorInputPort("fallback_centroid", 3)
        self.DeclareVectorOutputPort(
            "centroid", 3, self._calc_centroid, prerequisites_of_calc={self._image.ticket(), self._fallback.ticket()}
        )

    def centroid_of_image(self, rgb: np.ndarray) -> tuple[np.ndarray, float]:
        return mask_centroid(segment_target(rgb, self.config))

    def _calc_centroid(self, context, output):
        image = self._image.Eval(context)
        if image.width() != self.width or image.height() != self.height:
            raise ValueError(f"color_image: expected {self.width}x{self.height}, got {image.width()}x{image.height()}")
        uv, area = self.centroid_of_image(image.data)
        if area >= self.config.min_visible_pixels:
            output.SetFromVector([uv[0], uv[1], 1.0])
        elif self._fallback.HasValue(context):
            fallback = self._fallback.Eval(context)
            output.SetFromVector([fallback[0], fallback[1], 0.0])
        else:
            output.SetFromVector([(self.width - 1) / 2.0, (self.height - 1) / 2.0, 0.0])
