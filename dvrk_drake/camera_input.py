"""A real camera (or video file / stream) as a Drake LeafSystem, and OpenCV detectors for the real tasks.

`CameraInput` reads frames with ``cv2.VideoCapture`` from a device index (``"0"``), a file path or a
stream URL, at a fixed period, and outputs ``camera_rgb`` (ImageRgba8U) and ``frame_time`` (s). A file
plays on the simulation clock: at context time t it shows the frame at t (frame index = t * fps), so a
test is reproducible; a live source shows the latest frame grabbed.

Detectors return ``(centroid (u, v) in pixels (u right, v down), found)``:
`detect_gauze` (a white/light, low-saturation blob), `detect_label` (a coloured label, HSV range,
hue wrapping when lower hue > upper hue), and `LabelDetector`, the same as a LeafSystem.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import cv2
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem
from pydrake.systems.sensors import ImageRgba8U

from dvrk_drake.validation import Range, check_fields
from dvrk_drake.vision import mask_centroid


@dataclass
class CameraInputConfig:
    source: str = "0"  # device index ("0"), file path or stream URL
    width: int = 640  # output size; frames of another size are resized
    height: int = 480
    period: float = 1.0 / 30.0  # s between reads

    def validate(self) -> "CameraInputConfig":
        if not isinstance(self.source, str) or not self.source:
            raise ValueError(f"CameraInputConfig.source must be a device index, file or URL, got {self.source!r}")
        check_fields(self, "CameraInputConfig", CAMERA_INPUT_RANGES)
        return self


# Frames an 8K camera gives, read at most once a millisecond and at least once a minute.
CAMERA_INPUT_RANGES = {
    "width": Range(2, 8192, "px", integer=True),
    "height": Range(2, 8192, "px", integer=True),
    "period": Range(1e-3, 60.0, "s"),
}


def _open_capture(source: str) -> tuple[cv2.VideoCapture, bool]:
    """(capture, is_file): a digit string is a device index; anything with '://' a stream."""
    is_device = source.isdigit()
    capture = cv2.VideoCapture(int(source) if is_device else source)
    if not capture.isOpened():
        raise ValueError(f"camera source {source!r} could not be opened by OpenCV VideoCapture")
    is_file = not is_device and "://" not in source
    return capture, is_file


class CameraInput(LeafSystem):
    """Frames from OpenCV VideoCapture as ``camera_rgb`` (ImageRgba8U) and ``frame_time`` (1)."""

    def __init__(self, config: CameraInputConfig):
        super().__init__()
        self.config = config.validate()
        self._capture, self._is_file = _open_capture(config.source)
        self._fps = float(self._capture.get(cv2.CAP_PROP_FPS)) or 1.0 / config.period
        self._next_index = 0  # next frame index the file capture will return
        self._lock = threading.Lock()
        self.frames_read = 0
        blank = ImageRgba8U(config.width, config.height)
        self._image_index = self.DeclareAbstractState(AbstractValue.Make(blank))
        self._time_index = self.DeclareDiscreteState(np.array([-1.0]))
        self.DeclareAbstractOutputPort(
            "camera_rgb",
            lambda: AbstractValue.Make(ImageRgba8U(config.width, config.height)),
            self._output_image,
            prerequisites_of_calc={self.all_state_ticket()},
        )
        self.DeclareVectorOutputPort(
            "frame_time",
            1,
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._time_index).value()),
            prerequisites_of_calc={self.xd_ticket()},
        )
        self.DeclareInitializationUnrestrictedUpdateEvent(self._grab)
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.period, 0.0, self._grab)

    def _read_frame(self, time_now: float):
        """(RGB frame, frame time) or (None, None) when nothing new is available."""
        with self._lock:
            if self._is_file:
                wanted = int(np.floor(time_now * self._fps + 1e-9))
                frame, index = None, None
                while self._next_index <= wanted:  # decode forward to the frame shown at this time
                    ok, candidate = self._capture.read()
                    if not ok:
                        break
                    frame, index = candidate, self._next_index
                    self._next_index += 1
                if frame is None:
                    return None, None
                frame_time = index / self._fps
            else:
                ok, frame = self._capture.read()
                if not ok:
                    return None, None
                frame_time = time_now
        self.frames_read += 1
        if frame.shape[1] != self.config.width or frame.shape[0] != self.config.height:
            frame = cv2.resize(frame, (self.config.width, self.config.height), interpolation=cv2.INTER_AREA)
        return cv2.cvtColor(frame, cv2.COLOR_BGR2RGBA), frame_time

    def _grab(self, context, state):
        rgba, frame_time = self._read_frame(context.get_time())
        if rgba is None:
            return EventStatus.DidNothing()
        image = ImageRgba8U(self.config.width, self.config.height)
        image.mutable_data[:] = rgba
        state.get_mutable_abstract_state(self._image_index).set_value(image)
        state.get_mutable_discrete_state(self._time_index).SetFromVector([frame_time])
        return EventStatus.Succeeded()

    def _output_image(self, context, output):
        output.set_value(context.get_abstract_state(self._image_index).get_value())

    def close(self) -> None:
        with self._lock:
            self._capture.release()


# ----------------------------------------------------------------------------------------------
# detectors


@dataclass
class BlobDetectorConfig:
    """HSV window (OpenCV ranges: H 0-179, S and V 0-255) and the smallest blob accepted (pixels)."""

    hsv_lower: tuple = (100, 120, 70)  # default: a blue label
    hsv_upper: tuple = (130, 255, 255)
    min_area: float = 20.0
    open_kernel: int = 3  # morphological opening removes speckle (0 = off)

    def validate(self) -> "BlobDetectorConfig":
        for name in ("hsv_lower", "hsv_upper"):
            value = getattr(self, name)
            if len(value) != 3 or not (0 <= value[0] <= 179 and 0 <= value[1] <= 255 and 0 <= value[2] <= 255):
                raise ValueError(f"BlobDetectorConfig.{name} must be (H 0-179, S 0-255, V 0-255), got {value!r}")
        Range(0.0, 8192.0 * 8192.0, "px").check("BlobDetectorConfig.min_area", self.min_area)
        Range(0, 255, "px", integer=True).check("BlobDetectorConfig.open_kernel", self.open_kernel)
        return self


#: White/light gauze: any hue, low saturation, high value [sugg thresholds; tune on the real scene].
GAUZE = BlobDetectorConfig(hsv_lower=(0, 0, 190), hsv_upper=(179, 60, 255), min_area=200.0, open_kernel=5)


def _rgb(image) -> np.ndarray:
    if isinstance(image, ImageRgba8U):
        image = image.data
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] not in (3, 4) or image.dtype != np.uint8:
        raise ValueError(f"image must be (H, W, 3|4) uint8 RGB(A) or ImageRgba8U, got {image.shape} {image.dtype}")
    return np.ascontiguousarray(image[..., :3])


def hsv_mask(image, config: BlobDetectorConfig) -> np.ndarray:
    """uint8 {0, 255} mask of the largest connected blob inside the HSV window (hue wraps if lower > upper)."""
    hsv = cv2.cvtColor(_rgb(image), cv2.COLOR_RGB2HSV)
    (h0, s0, v0), (h1, s1, v1) = config.hsv_lower, config.hsv_upper
    if h0 <= h1:
        mask = cv2.inRange(hsv, (h0, s0, v0), (h1, s1, v1))
    else:  # red-like hues straddle 0/180
        mask = cv2.inRange(hsv, (h0, s0, v0), (179, s1, v1)) | cv2.inRange(hsv, (0, s0, v0), (h1, s1, v1))
    if config.open_kernel > 0:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (config.open_kernel, config.open_kernel))
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if count <= 1:
        return np.zeros_like(mask)
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return np.where(labels == largest, 255, 0).astype(np.uint8)


def detect_blob(image, config: BlobDetectorConfig) -> tuple[np.ndarray, bool]:
    """Centroid (u, v) of the largest blob in the HSV window and whether it is at least min_area."""
    config.validate()
    centroid, area = mask_centroid(hsv_mask(image, config) > 0)
    found = area >= config.min_area
    return (centroid if found else np.array([np.nan, np.nan])), bool(found)


def detect_gauze(image, config: BlobDetectorConfig = GAUZE) -> tuple[np.ndarray, bool]:
    """The gauze pad: the largest white/light blob."""
    return detect_blob(image, config)


def detect_label(image, config: BlobDetectorConfig | None = None) -> tuple[np.ndarray, bool]:
    """A coloured label on a tool tip (HSV range in ``config``, default blue)."""
    return detect_blob(image, config or BlobDetectorConfig())


class LabelDetector(LeafSystem):
    """Input ``camera_rgb`` (ImageRgba8U); output ``centroid`` = (u, v, found) (NaN u, v when not found)."""

    def __init__(self, config: BlobDetectorConfig | None = None):
        super().__init__()
        self.config = (config or BlobDetectorConfig()).validate()
        self._image = self.DeclareAbstractInputPort("camera_rgb", AbstractValue.Make(ImageRgba8U(2, 2)))
        self.DeclareVectorOutputPort("centroid", 3, self._calc)

    def _calc(self, context, output):
        centroid, found = detect_blob(self._image.Eval(context), self.config)
        output.SetFromVector([centroid[0], centroid[1], 1.0 if found else 0.0])
