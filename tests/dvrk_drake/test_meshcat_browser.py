"""Meshcat on localhost, joint sliders, and a recorded page rendered by headless Chromium."""

import cv2
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from dvrk_drake import kinematics, meshcat_tools
from dvrk_drake.urdf_builder import PSM_METAL
from tests.chromium import CHROMIUM, run_chromium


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


@pytest.mark.browser
def test_recorded_page_renders_the_arm_in_headless_chromium(tmp_path):
    page = meshcat_tools.record_html(tmp_path / "view.html", duration=1.0)
    text = page.read_text()
    assert len(text) > 1_000_000 and "<html" in text.lower()
    assert not list(tmp_path.glob("*.tmp")), "atomic write left a temporary file"
    if not CHROMIUM.exists():
        pytest.skip("/usr/bin/chromium is absent: cannot render the recorded page")
    shot = tmp_path / "shot.png"
    run_chromium(tmp_path / "profile", page.as_uri(), "--virtual-time-budget=8000", f"--screenshot={shot}")
    image = cv2.imread(str(shot), cv2.IMREAD_COLOR)
    assert image is not None and image.shape[:2] == (600, 800)
    assert image.std() > 10, "screenshot is blank"
    b, g, r = (image[..., k].astype(int) for k in range(3))
    # PSM_METAL is clearly bluer than anything else in the default scene (neutral background, table, ECM).
    metal = np.array(PSM_METAL[:3]) * 255
    blue_over_red = metal[2] - metal[0]
    arm = (b - r > 0.4 * blue_over_red) & (b - g > 0.3 * (metal[2] - metal[1])) & (b > 80)
    assert arm.sum() > 500, f"only {arm.sum()} arm-coloured pixels"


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
