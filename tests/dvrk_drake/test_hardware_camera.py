"""The camera input system reads a video file written here and the OpenCV detectors find what was drawn."""

import cv2
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from dvrk_drake.camera_input import (
    BlobDetectorConfig,
    CameraInput,
    CameraInputConfig,
    LabelDetector,
    detect_gauze,
    detect_label,
)

WIDTH, HEIGHT, FPS, FRAMES = 320, 240, 20.0, 12


def _label_centre(k):
    return 60.0 + 15.0 * k, 80.0 + 6.0 * k


def _frame(k):
    """Grey tissue-like background, a white gauze pad, and a blue label (filled circle) moving right/down."""
    frame = np.full((HEIGHT, WIDTH, 3), (60, 70, 120), np.uint8)  # BGR
    cv2.rectangle(frame, (200, 150), (280, 210), (235, 235, 240), -1)
    u, v = _label_centre(k)
    # Sub-pixel centre via the shift argument (4 fractional bits).
    cv2.circle(frame, (int(round(u * 16)), int(round(v * 16))), 8 * 16, (200, 60, 20), -1, cv2.LINE_AA, shift=4)
    return frame


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("camera") / "label.avi")
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), FPS, (WIDTH, HEIGHT))
    assert writer.isOpened()
    for k in range(FRAMES):
        writer.write(_frame(k))
    writer.release()
    return path


def test_camera_system_plays_the_file_on_the_simulation_clock_and_finds_the_label(video):
    builder = DiagramBuilder()
    camera = builder.AddSystem(CameraInput(CameraInputConfig(source=video, width=WIDTH, height=HEIGHT, period=1 / FPS)))
    detector = builder.AddSystem(LabelDetector(BlobDetectorConfig(hsv_lower=(100, 120, 70), hsv_upper=(130, 255, 255))))
    builder.Connect(camera.GetOutputPort("camera_rgb"), detector.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    for k in range(0, FRAMES, 3):
        simulator.AdvanceTo(k / FPS + 1e-6)
        context = simulator.get_context()
        frame_time = camera.GetOutputPort("frame_time").Eval(camera.GetMyContextFromRoot(context))[0]
        assert frame_time == pytest.approx(k / FPS)
        u, v, found = detector.get_output_port().Eval(detector.GetMyContextFromRoot(context))
        assert found == 1.0
        assert np.hypot(u - _label_centre(k)[0], v - _label_centre(k)[1]) < 2.0, (k, u, v)
    image = camera.GetOutputPort("camera_rgb").Eval(camera.GetMyContextFromRoot(simulator.get_context()))
    assert (image.width(), image.height()) == (WIDTH, HEIGHT) and image.data[0, 0, 3] == 255
    camera.close()


def test_gauze_and_label_detectors_on_an_image():
    rgb = cv2.cvtColor(_frame(0), cv2.COLOR_BGR2RGB)
    (u, v), found = detect_gauze(rgb)
    assert found and abs(u - 240.0) < 1.0 and abs(v - 180.0) < 1.0
    (u, v), found = detect_label(rgb)
    assert found and np.hypot(u - 60.0, v - 80.0) < 0.5
    # Red straddles hue 0/180: the window wraps when lower hue > upper hue.
    red = np.zeros((50, 50, 3), np.uint8)
    red[20:30, 10:20] = (255, 0, 10)
    (u, v), found = detect_label(red, BlobDetectorConfig(hsv_lower=(170, 120, 70), hsv_upper=(10, 255, 255)))
    assert found and (u, v) == pytest.approx((14.5, 24.5))
    centroid, found = detect_label(np.zeros((50, 50, 3), np.uint8))
    assert not found and np.all(np.isnan(centroid))
    with pytest.raises(ValueError, match="uint8"):
        detect_label(np.zeros((5, 5), np.float32))


def test_a_source_that_cannot_be_opened_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="could not be opened"):
        CameraInput(CameraInputConfig(source=str(tmp_path / "missing.avi")))
