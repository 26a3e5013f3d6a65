"""Meshcat on localhost, joint sliders, and a recorded page rendered by headless Chromium."""

import cv2
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from dvrk_drake import kinematics, meshcat_tools
from dvrk_drake.urdf_builder import PSM_METAL
from tests.chromium import headless_chromium, require_chromium, wait_for


def test_meshcat_binds_localhost_and_sliders_drive_the_station():
    meshcat = meshcat_tools.start_meshcat()
    assert meshcat.web_url().startswith("http://localhost:")
    station = meshcat_tools.viewing_station(meshcat)
    names = meshcat_tools.add_joint_sliders(meshcat)
    assert len(names) == 11 and set(names) <= set(meshcat.GetSliderNames())
    meshcat.SetSliderValue("psm yaw", 0.3)
    meshcat.SetSliderValue("psm jaw", 0.8)
    values = meshcat_tools.read_joint_sliders(meshcat)
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    meshcat_tools._apply(station, context, values["psm"], values["jaw"][0], values["ecm"], [0.55, 0, 0.69])
    simulator.Initialize()
    simulator.AdvanceTo(0.1)
    assert station.GetOutputPort("psm_position_measured").Eval(context)[0] == pytest.approx(0.3)
    # The mimic fingers follow the jaw slider (the reason for not using JointSliders).
    plant_context = station.plant_context(context)
    finger = station.dvrk.joint("psm", "jaw_1")
    assert station.plant.GetPositions(plant_context)[finger.position_start()] == pytest.approx(0.4)
    assert meshcat.HasPath("/drake/visualizer/psm")


def arm_pixels(image: np.ndarray) -> int:
    """Pixels of the PSM's metal colour, clearly bluer than anything else in the default scene (neutral
    background, table, ECM)."""
    b, g, r = (image[..., k].astype(int) for k in range(3))
    metal = np.array(PSM_METAL[:3]) * 255
    arm = (b - r > 0.4 * (metal[2] - metal[0])) & (b - g > 0.3 * (metal[2] - metal[1])) & (b > 80)
    return int(arm.sum())


@pytest.mark.browser
def test_recorded_page_renders_the_arm_in_headless_chromium(tmp_path):
    page = meshcat_tools.record_html(tmp_path / "view.html", duration=1.0)
    text = page.read_text()
    assert len(text) > 1_000_000 and "<html" in text.lower()
    assert not list(tmp_path.glob("*.tmp")), "atomic write left a temporary file"
    require_chromium()
    with headless_chromium(tmp_path / "profile") as browser:
        browser.get(page.as_uri())

        def screenshot():
            image = cv2.imdecode(np.frombuffer(browser.get_screenshot_as_png(), np.uint8), cv2.IMREAD_COLOR)
            return image if arm_pixels(image) > 500 else None

        # Meshcat decodes the embedded scene and its meshes asynchronously: wait until the arm is drawn.
        image = wait_for(screenshot, 90.0, "the recorded page never drew 500 arm-coloured pixels")
    assert image.std() > 10, "screenshot is blank"
    assert image.shape[0] > 400 and image.shape[1] > 600


def test_write_text_atomically_replaces_whole_file(tmp_path):
    target = tmp_path / "sub" / "page.html"
    meshcat_tools.write_text_atomically(target, "old")
    meshcat_tools.write_text_atomically(target, "new")
    assert target.read_text() == "new" and len(list(target.parent.iterdir())) == 1


def test_scripted_motion_stays_within_limits():
    for t in np.linspace(0, 8, 200):
        psm, jaw, ecm, _ = meshcat_tools.scripted_motion(t, [0.55, 0, 0.69])
        assert np.all(psm >= kinematics.PSM_LIMITS[0]) and np.all(psm <= kinematics.PSM_LIMITS[1])
        assert kinematics.PSM_JAW_LIMITS[0] <= jaw <= kinematics.PSM_JAW_LIMITS[1]
        assert np.all(ecm >= kinematics.ECM_LIMITS[0]) and np.all(ecm <= kinematics.ECM_LIMITS[1])


def test_view_command_records_a_page(tmp_path, capsys):
    from diagrams.cli import main

    out = tmp_path / "recorded.html"
    assert main(["view", "--record", str(out), "--duration", "0.5"]) == 0
    assert out.stat().st_size > 1_000_000 and "wrote" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="--duration"):
        main(["view", "--record", str(out), "--duration", "-1"])
