"""Random smooth closed paths for the moving cube, and the part of the table the ECM sees.

The path recipe is SurRoL's ActiveTrack trajectory (docs/sources.md): 3 random points in each
of four boxes around a random split point, joined into a loop by an interpolating periodic cubic B-spline
(chord-length parameters), evaluated at evenly spaced parameters. Here it is drawn inside any
axis-aligned box, so that it can be scaled to the table area in the camera's view.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy import interpolate

from dvrk_drake.camera import CameraModel


def closed_path(rng: np.random.Generator, box, n_points: int = 2000) -> np.ndarray:
    """A closed XY loop (n_points, 2) inside box = (x_min, x_max, y_min, y_max); first point == path start.

    The loop is periodic: point n_points would be point 0 again.
    """
    x_min, x_max, y_min, y_max = (float(v) for v in box)
    if not (x_max > x_min and y_max > y_min):
        raise ValueError(f"box: expected (x_min, x_max, y_min, y_max) with min < max, got {box!r}")
    if int(n_points) < 16:
        raise ValueError(f"n_points: expected at least 16 points, got {n_points!r}")
    mean_x, mean_y = 0.5 * (x_min + x_max), 0.5 * (y_min + y_max)
    ptp_x, ptp_y = x_max - x_min, y_max - y_min
    split_x = rng.uniform(mean_x - 0.1 * ptp_x, mean_x + 0.1 * ptp_x)
    split_y = rng.uniform(mean_y - 0.1 * ptp_y, mean_y + 0.1 * ptp_y)

    def three(x_lo, x_hi, y_lo, y_hi):
        return np.column_stack([rng.uniform(x_lo, x_hi, 3), rng.uniform(y_lo, y_hi, 3)])

    upper_left = three(x_min, split_x, split_y, y_max)
    lower_left = three(x_min, split_x, y_min, split_y)
    lower_right = three(split_x, x_max, y_min, split_y)
    upper_right = three(split_x, x_max, split_y, y_max)
    upper_left = upper_left[np.argsort(-upper_left[:, 1])]
    lower_left = lower_left[np.argsort(-lower_left[:, 1])]
    lower_right = lower_right[np.argsort(lower_right[:, 0])]
    upper_right = upper_right[np.argsort(-upper_right[:, 0])]
    knots = np.vstack([upper_left, lower_left, lower_right, upper_right, upper_left[:1]])
    chord = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(knots, axis=0), axis=1))]
    tck, _ = interpolate.splprep([knots[:, 0], knots[:, 1]], u=chord / chord[-1], s=0.0, per=1, k=3)
    # n_points + 1 samples over [0, 1] close the loop; the last one repeats the first and is dropped.
    x, y = interpolate.splev(np.linspace(0.0, 1.0, int(n_points) + 1), tck)
    path = np.column_stack([x, y])[:-1]
    # The spline may overshoot its knots a little: squeeze the loop back into the box about its centre.
    centre = np.array([mean_x, mean_y])
    half = np.array([0.5 * ptp_x, 0.5 * ptp_y])
    overshoot = np.max(np.abs(path - centre) / half)
    if overshoot > 1.0:
        path = centre + (path - centre) / overshoot
    return path


def view_workspace(camera: CameraModel, X_W_camera, plane_z: float, image_fraction: float = 0.7, limits=None) -> tuple:
    """The largest axis-aligned box (x_min, x_max, y_min, y_max) on the plane z = plane_z whose points all
    project into the central ``image_fraction`` of the image (both axes), optionally intersected with
    ``limits`` (same form, e.g. the table top). Its centre is the footprint centroid."""
    if not 0.0 < image_fraction <= 1.0:
        raise ValueError(f"image_fraction: expected a value in (0, 1], got {image_fraction!r}")
    w, h = camera.width - 1.0, camera.height - 1.0
    margin_u, margin_v = 0.5 * (1.0 - image_fraction) * w, 0.5 * (1.0 - image_fraction) * h
    edge = np.linspace(0.0, 1.0, 9)
    border = np.vstack(
        [
            np.column_stack([margin_u + edge * (w - 2 * margin_u), np.full(9, margin_v)]),
            np.column_stack([np.full(9, w - margin_u), margin_v + edge * (h - 2 * margin_v)]),
            np.column_stack([w - margin_u - edge * (w - 2 * margin_u), np.full(9, h - margin_v)]),
            np.column_stack([np.full(9, margin_u), h - margin_v - edge * (h - 2 * margin_v)]),
        ]
    )
    footprint = camera.back_project_to_plane(border, X_W_camera, plane_z)[:, :2].astype(np.float32)
    polygon = cv2.convexHull(footprint)
    moments = cv2.moments(polygon)
    centre = np.array([moments["m10"], moments["m01"]]) / moments["m00"]
    half_extent = 0.5 * (footprint.max(axis=0) - footprint.min(axis=0))

    def fits(scale):
        corners = centre + half_extent * scale * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]])
        inside = all(cv2.pointPolygonTest(polygon, (float(c[0]), float(c[1])), False) >= 0 for c in corners)
        if limits is not None:
            inside = (
                inside
                and corners[:, 0].min() >= limits[0]
                and corners[:, 0].max() <= limits[1]
                and corners[:, 1].min() >= limits[2]
                and corners[:, 1].max() <= limits[3]
            )
        return inside

    low, high = 0.0, 1.0
    for _ in range(40):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if fits(middle) else (low, middle)
    if low <= 1e-6:
        raise ValueError("limits: no part of the requested area is in the camera's view")
    half = half_extent * low * (1.0 - 1e-4)  # margin for the float32 polygon test
    return (centre[0] - half[0], centre[0] + half[0], centre[1] - half[1], centre[1] + half[1])
