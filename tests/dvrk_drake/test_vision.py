"""Camera model and target vision: rendered (VTK + OpenCV) and analytic centroids agree."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.geometry import Box
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.framework import DiagramBuilder

from dvrk_drake.camera import CameraConfig, CameraModel, add_ecm_camera
from dvrk_drake.vision import (
    AnalyticTargetVision,
    RenderedTargetVision,
    VisionConfig,
    box_silhouette_centroid,
    segment_target,
)

TARGET_RGBA = np.array([230, 25, 75, 255]) / 255.0
DISTRACTOR_RGBA = [
    np.array(c + (255,)) / 255.0
    for c in [(60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180), (70, 240, 240)]
]
CUBE = 0.03


def _scene(width=320, height=240):
    """A camera body welded above the origin looking down, a free target cube and six free distractor cubes."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    inertia = SpatialInertia.SolidBoxWithMass(0.1, CUBE, CUBE, CUBE)
    tip = plant.AddRigidBody("scope_tip", inertia)
    # Tip frame z along the view direction (down); the camera adds Rz(pi).
    X_W_tip = RigidTransform(RollPitchYaw(np.pi, 0.0, 0.3), [0.0, 0.0, 0.4])
    plant.WeldFrames(plant.world_frame(), tip.body_frame(), X_W_tip)
    cubes = []
    for index, rgba in enumerate([TARGET_RGBA] + DISTRACTOR_RGBA):
        body = plant.AddRigidBody(f"cube_{index}", inertia)
        plant.RegisterVisualGeometry(body, RigidTransform(), Box(CUBE, CUBE, CUBE), f"cube_{index}", rgba)
        cubes.append(body)
    plant.Finalize()
    config = CameraConfig(enabled=True, width=width, height=height)
    sensor = add_ecm_camera(builder, plant, scene_graph, tip, config)
    vision = builder.AddSystem(RenderedTargetVision(width, height))
    builder.Connect(sensor.color_image_output_port(), vision.get_input_port(0))
    diagram = builder.Build()
    return diagram, plant, sensor, vision, cubes, CameraModel(config), X_W_tip


def _random_pose_in_view(rng, camera, X_W_camera, margin_px=25):
    uv = rng.uniform([margin_px, margin_px], [camera.width - margin_px, camera.height - margin_px])
    depth_plane_z = rng.uniform(-0.05, 0.05)
    p = camera.back_project_to_plane(uv, X_W_camera, depth_plane_z)
    rotation = RollPitchYaw(rng.uniform(-np.pi, np.pi, 3))
    return RigidTransform(rotation, p)


def _hull_overlaps(camera, X_W_camera, X_a, X_b):
    import cv2

    from dvrk_drake.vision import _UNIT_CUBE_CORNERS

    hulls = []
    for X in (X_a, X_b):
        corners = (_UNIT_CUBE_CORNERS * CUBE * 1.8) @ X.rotation().matrix().T + X.translation()
        hulls.append(cv2.convexHull(camera.project(corners, X_W_camera).astype(np.float32)))
    area, _ = cv2.intersectConvexConvex(hulls[0], hulls[1])
    return area > 0


def test_camera_model_intrinsics_and_projection_round_trip():
    camera = CameraModel(CameraConfig(width=640, height=480))
    np.testing.assert_allclose(camera.K[0, 0], 240.0 / np.tan(np.pi / 6), rtol=1e-12)
    np.testing.assert_allclose(camera.image_centre, [319.5, 239.5])
    X_W_camera = RigidTransform(RollPitchYaw(2.5, 0.1, -0.4), [0.1, 0.2, 0.5])
    uv = np.array([[10.0, 20.0], [319.5, 239.5], [600.0, 400.0]])
    points = camera.back_project_to_plane(uv, X_W_camera, 0.0)
    np.testing.assert_allclose(points[:, 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(camera.project(points, X_W_camera), uv, atol=1e-9)
    # A point behind the camera has no pixel.
    behind = X_W_camera.translation() - 0.1 * X_W_camera.rotation().matrix()[:, 2]
    assert np.all(np.isnan(camera.project(behind, X_W_camera)))


def test_camera_config_rejects_bad_values():
    with pytest.raises(ValueError, match="width"):
        CameraModel(CameraConfig(width=0))
    with pytest.raises(ValueError, match="fov_y"):
        CameraModel(CameraConfig(fov_y=4.0))
    with pytest.raises(ValueError, match="near/far"):
        CameraModel(CameraConfig(near=1.0, far=0.5))


def test_rendered_and_analytic_centroids_agree_over_100_random_poses():
    diagram, plant, sensor, vision, cubes, camera, X_W_tip = _scene()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    vision_context = vision.GetMyContextFromRoot(context)
    X_W_camera = camera.X_W_camera(X_W_tip)
    rng = np.random.default_rng(7)
    errors, distractors_seen = [], 0
    for _ in range(100):
        X_target = _random_pose_in_view(rng, camera, X_W_camera)
        plant.SetFreeBodyPose(plant_context, cubes[0], X_target)
        for body in cubes[1:]:
            # Distractors in view, but never overlapping the target's image (it must stay fully visible).
            for _attempt in range(50):
                X = _random_pose_in_view(rng, camera, X_W_camera, margin_px=10)
                if not _hull_overlaps(camera, X_W_camera, X_target, X):
                    break
            else:
                X = RigidTransform([5.0, 5.0, -5.0])
            plant.SetFreeBodyPose(plant_context, body, X)
        rendered = vision.get_output_port(0).Eval(vision_context)
        analytic_uv, in_view, area = box_silhouette_centroid(camera, X_W_camera, X_target, CUBE)
        assert in_view and rendered[2] == 1.0
        errors.append(np.linalg.norm(rendered[:2] - analytic_uv))
        image = sensor.color_image_output_port().Eval(sensor.GetMyContextFromRoot(context)).data
        distractors_seen += int(
            (np.count_nonzero(image[..., :3].max(axis=2) - image[..., :3].min(axis=2) > 100) - area) > 200
        )
    assert max(errors) < 1.0, f"max centroid disagreement {max(errors):.3f} px"
    assert distractors_seen > 90  # the distractors really were in the images


def test_out_of_view_target_gives_clamped_fallback_and_flag():
    diagram, plant, sensor, vision, cubes, camera, X_W_tip = _scene()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    X_W_camera = camera.X_W_camera(X_W_tip)
    far_right = camera.back_project_to_plane(np.array([camera.width * 3.0, camera.image_centre[1]]), X_W_camera, 0.0)
    X_target = RigidTransform(far_right)
    plant.SetFreeBodyPose(plant_context, cubes[0], X_target)
    for k, body in enumerate(cubes[1:]):
        plant.SetFreeBodyPose(plant_context, body, RigidTransform([5.0 + k, 5.0, -5.0]))
    uv, in_view, _ = box_silhouette_centroid(camera, X_W_camera, X_target, CUBE)
    assert not in_view
    np.testing.assert_allclose(uv, [camera.width - 1, camera.image_centre[1]], atol=1e-6)
    rendered = vision.get_output_port(0).Eval(vision.GetMyContextFromRoot(context))
    assert rendered[2] == 0.0  # unconnected fallback: image centre, flagged out of view
    np.testing.assert_allclose(rendered[:2], camera.image_centre)
    # Behind the camera: still a defined pixel on the image border.
    behind = RigidTransform(
        X_W_camera.translation()
        - 0.2 * X_W_camera.rotation().matrix()[:, 2]
        + 0.05 * X_W_camera.rotation().matrix()[:, 0]
    )
    uv, in_view, _ = box_silhouette_centroid(camera, X_W_camera, behind, CUBE)
    assert not in_view and np.all(np.isfinite(uv)) and uv[0] == camera.width - 1


def test_partially_visible_target_uses_visible_area_in_both_modes():
    diagram, plant, sensor, vision, cubes, camera, X_W_tip = _scene()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    X_W_camera = camera.X_W_camera(X_W_tip)
    for k, body in enumerate(cubes[1:]):
        plant.SetFreeBodyPose(plant_context, body, RigidTransform([5.0 + k, 5.0, -5.0]))
    edge = camera.back_project_to_plane(np.array([camera.width - 1.0, camera.height / 2]), X_W_camera, 0.0)
    X_target = RigidTransform(edge)
    plant.SetFreeBodyPose(plant_context, cubes[0], X_target)
    uv, in_view, area = box_silhouette_centroid(camera, X_W_camera, X_target, CUBE)
    rendered = vision.get_output_port(0).Eval(vision.GetMyContextFromRoot(context))
    assert in_view and rendered[2] == 1.0
    assert uv[0] > camera.width - 20  # centroid of the visible half, not of the whole cube
    assert np.linalg.norm(rendered[:2] - uv) < 1.0


def test_segmentation_ignores_other_colours_and_validates_input():
    image = np.zeros((20, 30, 3), dtype=np.uint8)
    image[2:6, 3:9] = (230, 25, 75)  # target (4 x 6)
    image[10:15, 10:20] = (60, 180, 75)  # green distractor
    image[10:15, 22:28] = (245, 130, 48)  # orange distractor
    image[16:19, 0:5] = (200, 200, 200)  # grey
    mask = segment_target(image, VisionConfig())
    assert mask.sum() == 24 and mask[2:6, 3:9].all()
    with pytest.raises(ValueError, match="rgb"):
        segment_target(np.zeros((4, 4), dtype=np.uint8), VisionConfig())
    with pytest.raises(ValueError, match="hue_tolerance"):
        VisionConfig(hue_tolerance=0).validate()


def test_analytic_vision_system_uses_ecm_kinematics():
    from dvrk_drake import kinematics

    camera = CameraModel(CameraConfig(width=320, height=240))
    X_W_rcm = RigidTransform(RollPitchYaw(0.0, 0.0, 0.0), [0.0, 0.0, 0.3])
    vision = AnalyticTargetVision(camera, X_W_rcm, CUBE)
    context = vision.CreateDefaultContext()
    q = np.array([0.1, -0.05, 0.1, 0.0])
    X_W_camera = X_W_rcm.GetAsMatrix4() @ kinematics.ecm_forward(q) @ camera.X_ecmtip_camera.GetAsMatrix4()
    target = camera.back_project_to_plane(np.array([100.0, 150.0]), X_W_camera, 0.05)
    vision.get_input_port(0).FixValue(context, q)
    vision.get_input_port(1).FixValue(context, np.r_[target, 0.4])
    centroid = vision.get_output_port(0).Eval(context)
    X_W_target = RigidTransform(RollPitchYaw(0.0, 0.0, 0.4), target)
    expected, in_view, _ = box_silhouette_centroid(camera, X_W_camera, X_W_target, CUBE)
    assert centroid[2] == 1.0 and in_view
    np.testing.assert_allclose(centroid[:2], expected, atol=1e-9)
    assert np.linalg.norm(centroid[:2] - [100.0, 150.0]) < 5.0  # near the centre's projection
