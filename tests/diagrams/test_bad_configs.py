"""Bad task, plant and camera configs, bad config files and bad sweep records, table by table: each is refused
with a message naming the file, the field, the value and the accepted range; none is accepted silently,
none raises anything but ValueError, none hangs."""

from __future__ import annotations

import json
import os

import pytest

from diagrams.experiments.sweep import RESULT_FILE, SweepLock, load_result
from diagrams.pipeline import load_task_config
from dvrk_drake.camera import CameraConfig
from dvrk_drake.camera_input import BlobDetectorConfig, CameraInputConfig
from dvrk_drake.plant import PlantConfig
from dvrk_drake.yaml_config import load_validated

TASK_FIELDS = [  # (task, YAML, what the message names)
    ("psm-reach", "success_threshold: 1.0e9", r"success_threshold: expected a finite number in \[0\.0001, 0\.03\] m"),
    ("psm-reach", "success_threshold: 0", r"success_threshold: .* in \[0\.0001, 0\.03\] m, got 0"),
    ("psm-reach", "step_bound: 1.0e6", r"step_bound: .* in \[1e-05, 0\.01\] m"),
    ("psm-reach", "state_scale: 1.0e-320", r"state_scale: .* in \[0\.001, 1\] m"),
    ("psm-reach", "goal_height: .nan", r"goal_height: .* in \[0, 0\.05\] m, got nan"),
    ("psm-reach", "gauze_margin: -0.01", r"gauze_margin: .* in \[0, 0\.05\] m"),
    ("psm-reach", "start_noise: .inf", r"start_noise: .* got inf"),
    ("psm-reach", "start_tip_xyz: [10.0, 0.0, 0.745]", r"start_tip_xyz\[0\]: .* in \[-3, 3\] m"),
    ("psm-reach", "start_tip_xyz: [0.55, 0.0, 1.2]", r"start_tip_xyz: .* m from the PSM's remote centre"),
    ("psm-reach", "max_episode_steps: 100000000", r"max_episode_steps: expected an integer in \[1, 100000\]"),
    ("psm-reach", "control_period: 1.0e-9", r"control_period: .* in \[0\.001, 1\] s"),
    ("psm-reach", "measurement_timeout: 1.0e9", r"measurement_timeout: .* in \[0\.001, 10\] s"),
    ("psm-reach", "camera: {width: 1000000000}", r"CameraConfig\.width: expected an integer in \[2, 8192\]"),
    ("psm-reach", "camera: {fov_y: 4.0}", r"CameraConfig\.fov_y: .* in \[0\.01, 3\.1\] rad"),
    ("psm-reach", "camera: {tip_camera_xyz: [0, 0, 1.0e308]}", r"tip_camera_xyz\[2\]: .* in \[-0\.5, 0\.5\] m"),
    ("ecm-static", "path_points: 300000000", r"path_points: expected an integer in \[16, 100000\]"),
    ("ecm-static", "success_threshold: 1.0e9", r"success_threshold: .* in \[0\.5, 120\] px"),
    ("ecm-static", "state_scale: 1.0e-320", r"state_scale: .* in \[1, 640\] px"),
    ("ecm-static", "step_bound: 1.0e6", r"step_bound: .* in \[1e-05, 0\.052\] rad"),
    ("ecm-static", "distractor_min_distance: .nan", r"distractor_min_distance: .* got nan"),
    ("ecm-static", "points_per_step: 100000", r"points_per_step: expected an integer in \[0, 1000\]"),
    ("ecm-static", "camera: {height: 1}", r"CameraConfig\.height: expected an integer in \[2, 8192\]"),
    ("ecm-static", "vision_config: {min_visible_pixels: 1.0e12}", r"VisionConfig\.min_visible_pixels: .* px"),
    ("ecm-static", "vision_config: {target_rgb: [300, 0, 0]}", r"VisionConfig\.target_rgb\[0\]: .* \[0, 255\]"),
    ("psm-reach-around", "wall_height: 1.0e9", r"PsmReachAroundConfig\.wall_height: .* in \[0\.001, 0\.1\] m"),
    ("psm-reach-around", "wall_thickness: -0.006", r"PsmReachAroundConfig\.wall_thickness"),
    ("psm-gauze-retrieve", "grasp_tolerance: .nan", r"PsmGauzeRetrieveConfig\.grasp_tolerance: .* got nan"),
    ("psm-gauze-retrieve", "lift_height: [0.03, 1.0e300]", r"PsmGauzeRetrieveConfig\.lift_height\[1\]"),
    ("psm-needle-pick", "yaw_step_bound: 1.0e6", r"PsmNeedlePickConfig\.yaw_step_bound: .* in \[0\.0001, 0\.5\] rad"),
    ("psm-reach-around", "collision_penalty: 1.0e9", r"collision_penalty: .* in \[0, 100\] reward units"),
    ("psm-peg-transfer", "tool_radius: 1.0e9", r"PsmPegTransferConfig\.tool_radius: .* in \[0, 0\.01\] m"),
    ("psm-bi-peg-transfer", "tool_length: .nan", r"PsmBiPegTransferConfig\.tool_length: .* got nan"),
    ("psm-needle-regrasp", "collision_penalty: -1", r"PsmNeedleRegraspConfig\.collision_penalty"),
    ("psm-gauze-retrieve", "shaft_radius: 1.0e9", r"PsmGauzeRetrieveConfig\.shaft_radius: .* in \[0, 0\.01\] m"),
    ("psm-reach-around", "instrument_contact: shaft", r"instrument_contact: expected one of \('whole', 'distal'\)"),
    ("psm-reach", "success_threshold: 0.003\nsuccess_threshold: 0.5", r"duplicate key 'success_threshold' \(line 2"),
    ("psm-reach", "camera: {width: 320, width: 64}", r"duplicate key 'width'"),
]


@pytest.mark.parametrize("task, text, message", TASK_FIELDS, ids=[f"{t}:{y}" for t, y, _ in TASK_FIELDS])
def test_a_task_config_outside_what_the_task_can_be_is_refused_by_file_field_value_and_range(
    tmp_path, task, text, message
):
    path = tmp_path / "task.yaml"
    path.write_text(text + "\n")
    with pytest.raises(ValueError, match=message) as error:
        load_task_config(task, path)
    assert str(path) in str(error.value)


PLANT_FIELDS = [
    ("scene: {cube_size: .inf}", r"SceneConfig\.cube_size: .* in \[0\.001, 0\.1\] m, got inf"),
    ("scene: {cube_size: 0.0}", r"SceneConfig\.cube_size"),
    ("scene: {distractor_count: 1000000}", r"SceneConfig\.distractor_count: expected an integer in \[0, 64\]"),
    ("scene: {tray_xyz: [0.55, 0.0, 1.0e300]}", r"SceneConfig\.tray_xyz\[2\]: .* in \[-3, 3\] m"),
    ("scene: {obstacle_sizes: [[0.01, 0.01, 1.0e9]]}", r"SceneConfig\.obstacle_sizes\[0\]\[2\]"),
    (
        "psm_mount: {xyz: [0.5, 0.07, 0.85], rpy_deg: [0.0, 0.0, 1.0e308]}",
        r"psm_mount\.rpy_deg\[2\]: .* \[-360, 360\] deg",
    ),
    ("ecm_mount: {xyz: [1.0e9, 0.0, 0.9], rpy_deg: [0, 0, 0]}", r"ecm_mount\.xyz\[0\]: .* in \[-3, 3\] m"),
    ("time_step: 1.0e-320", r"PlantConfig\.time_step: .* in \[1e-05, 0\.1\] s"),
    ("effort_scale: .nan", r"PlantConfig\.effort_scale: .* got nan"),
    ("psm_gains: {kp: [1, 1, 1, 1, 1, 1, 1.0e300], kd: [0, 0, 0, 0, 0, 0, 0]}", r"psm_gains\.kp\[6\]"),
]


@pytest.mark.parametrize("text, message", PLANT_FIELDS, ids=[y for y, _ in PLANT_FIELDS])
def test_a_plant_config_outside_a_lab_cell_is_refused_by_field_value_and_range(tmp_path, text, message):
    path = tmp_path / "plant.yaml"
    path.write_text(text + "\n")
    with pytest.raises(ValueError, match=message):
        load_validated(PlantConfig, path)


def test_a_camera_of_a_billion_pixels_is_refused_before_anything_renders():
    with pytest.raises(ValueError, match=r"CameraConfig\.width: expected an integer in \[2, 8192\] px, got 1000000000"):
        CameraConfig(width=1_000_000_000).validate()
    with pytest.raises(ValueError, match=r"CameraConfig\.width: expected an integer .* got 320\.5"):
        CameraConfig(width=320.5).validate()


def _fifo(tmp_path):
    path = tmp_path / "config.yaml"
    os.mkfifo(path)
    return path


CONFIG_FILES = {  # name: (make the path, message)
    "a FIFO (would block)": (_fifo, r"config .*config\.yaml: expected a regular file, got a FIFO"),
    "/dev/zero (endless)": (
        lambda tmp: "/dev/zero",
        r"config /dev/zero: expected a regular file, got a character device",
    ),
    "a folder": (lambda tmp: tmp, r"expected a regular file, got a folder"),
    "missing": (lambda tmp: tmp / "missing.yaml", r"missing\.yaml: cannot read it"),
    "2 MB": (
        lambda tmp: _write(tmp / "big.yaml", "# " + "x" * (2 << 20)),
        r"big\.yaml: larger than the 1,048,576 bytes",
    ),
    "not UTF-8": (lambda tmp: _write(tmp / "latin.yaml", b"mode: \xe9"), r"latin\.yaml: not UTF-8"),
}


def _write(path, data):
    path.write_bytes(data if isinstance(data, bytes) else data.encode())
    return path


@pytest.mark.timeout(20)
@pytest.mark.parametrize("name", sorted(CONFIG_FILES))
def test_a_config_path_that_is_no_small_regular_file_is_refused_without_waiting(tmp_path, name):
    make, message = CONFIG_FILES[name]
    with pytest.raises(ValueError, match=message):
        load_task_config("psm-reach", make(tmp_path))


SWEEP_RECORDS = {  # name: (result.json text, what stderr names)
    "nested 100,000 deep": ("[" * 100_000 + "]" * 100_000, "nested 100000 deep; at most 200"),
    "duplicate key": ('{"value": 1, "value": 2}', "duplicate key 'value'"),
    "not an object": ("[1, 2]", "not a result record"),
    "truncated": ('{"value": {"scores": [1, 2', "not valid JSON"),
}


@pytest.mark.parametrize("name", sorted(SWEEP_RECORDS))
def test_a_bad_sweep_record_is_moved_aside_and_named(tmp_path, capsys, name):
    text, message = SWEEP_RECORDS[name]
    (tmp_path / RESULT_FILE).write_text(text)
    assert load_result(tmp_path) is None
    assert message in capsys.readouterr().err
    assert (tmp_path / (RESULT_FILE + ".corrupt")).exists() and not (tmp_path / RESULT_FILE).exists()


def test_a_sweep_record_with_nan_as_json_writes_it_still_loads(tmp_path):
    (tmp_path / RESULT_FILE).write_text(json.dumps({"value": {"score": float("nan")}}))
    assert load_result(tmp_path)["value"]["score"] != 0.0


def test_a_sweep_lock_that_is_a_folder_is_refused_by_name(tmp_path):
    (tmp_path / "sweep.lock").mkdir()
    with pytest.raises(RuntimeError, match=r"sweep\.lock: expected a file holding a pid, got a folder"):
        with SweepLock(tmp_path):
            pass


HARDWARE_CAMERA = {  # name: (config, message)
    "width 1e9": (lambda: CameraInputConfig(width=1_000_000_000), r"CameraInputConfig\.width: .* \[2, 8192\] px"),
    "period inf": (lambda: CameraInputConfig(period=float("inf")), r"CameraInputConfig\.period: .* got inf"),
    "min_area NaN": (lambda: BlobDetectorConfig(min_area=float("nan")), r"BlobDetectorConfig\.min_area: .* got nan"),
    "open_kernel 1e6": (lambda: BlobDetectorConfig(open_kernel=10**6), r"BlobDetectorConfig\.open_kernel: .* 255\]"),
}


@pytest.mark.parametrize("name", sorted(HARDWARE_CAMERA))
def test_a_hardware_camera_setting_outside_what_a_camera_gives_is_refused(name):
    make, message = HARDWARE_CAMERA[name]
    with pytest.raises(ValueError, match=message):
        make().validate()
