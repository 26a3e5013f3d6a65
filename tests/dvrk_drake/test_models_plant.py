"""Generated URDFs, the Drake plant against the analytic kinematics, and the station's contract ports."""

import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed
from pydrake.geometry import SceneGraph
from pydrake.systems.analysis import Simulator

from dvrk_drake import kinematics, urdf_builder
from dvrk_drake.paths import MODELS_DIR
from dvrk_drake.plant import PlantConfig, build_plant, mimic_joints
from dvrk_drake.scenario import DvrkScenario, SimulatedDriver, load_scenario
from dvrk_drake.station import make_station
from tests.dvrk_drake.fake_rig import CONTRACT_INPUTS, CONTRACT_OUTPUTS, station_ports


@pytest.fixture(scope="module")
def dvrk():
    return build_plant(PlantConfig(), SceneGraph())


def test_committed_urdfs_equal_generated():
    for name, text in urdf_builder.generated_files().items():
        path = MODELS_DIR / name
        assert path.is_file(), f"models/{name} missing: run python -m dvrk_drake.urdf_builder"
        assert path.read_text() == text, f"models/{name} is stale: run python -m dvrk_drake.urdf_builder"


def test_every_link_has_mass_and_mimic_followers_are_bounded_revolute():
    import xml.etree.ElementTree as ET

    for arm in ("psm", "ecm"):
        root = ET.parse(MODELS_DIR / f"{arm}.urdf").getroot()
        for link in root.iter("link"):
            mass = link.find("inertial/mass")
            assert mass is not None and float(mass.get("value")) > 0, link.get("name")
            inertia = link.find("inertial/inertia")
            assert all(float(inertia.get(k)) > 0 for k in ("ixx", "iyy", "izz")), link.get("name")
        followers = [j for j in root.iter("joint") if j.find("mimic") is not None]
        assert followers and all(j.get("type") == "revolute" for j in followers)
    assert {m.follower: m.multiplier for m in mimic_joints("psm")} == {
        "pitch_back": 1.0,
        "pitch_top": -1.0,
        "jaw_1": 0.5,
        "jaw_2": -0.5,
    }


def test_collision_geometry_is_the_visual_shapes_of_the_instrument_and_the_scene_parts(dvrk):
    import xml.etree.ElementTree as ET

    def shapes(link, tag):
        return [(e.find("origin").attrib, [(g.tag, g.attrib) for g in e.find("geometry")]) for e in link.iter(tag)]

    for name in ("psm", "ecm", "table", "tray_pad", "gauze", "needle", "cube_red"):
        for link in ET.parse(MODELS_DIR / f"{name}.urdf").getroot().iter("link"):
            colliding = link.get("name") in urdf_builder.PSM_COLLIDING_LINKS or name not in ("psm", "ecm")
            assert shapes(link, "collision") == (shapes(link, "visual") if colliding else []), link.get("name")
    # SceneGraph holds them (6 instrument shapes, the table's top and legs, the tray's plate, pad and walls) on
    # the bodies' frames, as Drake's parser would place them; the plant registers none (no contact query, no
    # contact force), and every pair is filtered.
    from pydrake.geometry import Role
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant

    assert dvrk.plant.num_collision_geometries() == 0
    scene_graph = SceneGraph()
    parsed = MultibodyPlant(0.01)
    parsed.RegisterAsSourceForSceneGraph(scene_graph)
    for name in ("psm", "ecm", "table", "tray_pad"):
        Parser(parsed).AddModels(str(MODELS_DIR / f"{name}.urdf"))
    parsed.Finalize()

    def collision_geometry(inspector):
        return {
            inspector.GetName(g): (
                inspector.GetName(inspector.GetFrameId(g)),
                repr(inspector.GetShape(g)),
                inspector.GetPoseInFrame(g).GetAsMatrix4().round(12).tolist(),
            )
            for g in inspector.GetAllGeometryIds(Role.kProximity)
        }

    ours = SceneGraph()
    build_plant(PlantConfig(), ours)
    expected = collision_geometry(scene_graph.model_inspector())
    assert len(expected) == 6 + 5 + 6 and collision_geometry(ours.model_inspector()) == expected


def test_plant_fk_equals_analytic_kinematics(dvrk):
    plant = dvrk.plant
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(7)
    frames = {
        arm: (
            plant.GetFrameByName(f"{arm}_rcm", getattr(dvrk, arm)),
            plant.GetFrameByName(f"{arm}_tool_tip_link", getattr(dvrk, arm)),
        )
        for arm in ("psm", "ecm")
    }
    jaw_tip = plant.GetFrameByName("psm_jaw_tip_link", dvrk.psm)
    for _ in range(30):
        q_psm = rng.uniform(*kinematics.PSM_LIMITS)
        q_ecm = rng.uniform(*kinematics.ECM_LIMITS)
        dvrk.set_positions(context, psm_q=q_psm, jaw=0.2, ecm_q=q_ecm)
        X_psm = plant.CalcRelativeTransform(context, *frames["psm"]).GetAsMatrix4()
        X_ecm = plant.CalcRelativeTransform(context, *frames["ecm"]).GetAsMatrix4()
        np.testing.assert_allclose(X_psm, kinematics.psm_forward(q_psm), atol=1e-9)
        np.testing.assert_allclose(X_ecm, kinematics.ecm_forward(q_ecm), atol=1e-9)
        X_jaw = plant.CalcRelativeTransform(context, frames["psm"][0], jaw_tip).GetAsMatrix4()
        np.testing.assert_allclose(X_jaw, kinematics.psm_jaw_tip(q_psm), atol=1e-9)
    # Check values computed from the dVRK DH tables (docs/sources.md), through the plant.
    dvrk.set_positions(context, psm_q=[0.1, -0.2, 0.15, 0.3, -0.4, 0.5], ecm_q=[0.2, -0.3, 0.15, 0.5])
    np.testing.assert_allclose(
        plant.CalcRelativeTransform(context, *frames["psm"]).translation(), [0.014945, 0.031684, -0.138463], atol=1e-5
    )
    np.testing.assert_allclose(
        plant.CalcRelativeTransform(context, *frames["ecm"]).translation(), [0.028602, 0.044535, -0.141099], atol=1e-5
    )


def test_rcm_world_placement_defaults(dvrk):
    X = dvrk.X_W_psm_rcm
    np.testing.assert_allclose(X.translation(), [0.5071, 0.0736, 0.8524])
    np.testing.assert_allclose(X.rotation().matrix()[:2, :2], [[-0.342, 0.940], [-0.940, -0.342]], atol=1e-3)
    # ECM home: scope tip ~0.15 m from the pad centre, looking 60 deg down at it.
    tip = dvrk.X_W_ecm_rcm @ kinematics.ecm_forward(kinematics.ECM_HOME)[:3, 3]
    look = dvrk.X_W_ecm_rcm.rotation().matrix() @ kinematics.ecm_forward(kinematics.ECM_HOME)[:3, 2]
    pad = np.array([0.55, 0.0, PlantConfig().scene.pad_top_z])
    assert 0.1 < np.linalg.norm(pad - tip) < 0.2
    assert np.degrees(np.arcsin(-look[2])) == pytest.approx(60.0, abs=1.0)
    assert np.linalg.norm(np.cross(look, (pad - tip) / np.linalg.norm(pad - tip))) < 0.02
    # Upright image through camera.py's mount: image right = world -y, image down has a -x component.
    from pydrake.math import RigidTransform

    from dvrk_drake.camera import CameraModel

    R_W_camera = (
        CameraModel()
        .X_W_camera(dvrk.X_W_ecm_rcm @ RigidTransform(kinematics.ecm_forward(kinematics.ECM_HOME)))
        .rotation()
        .matrix()
    )
    np.testing.assert_allclose(R_W_camera[:, 0], [0, -1, 0], atol=1e-9)
    assert R_W_camera[0, 1] < -0.5


def test_config_loads_from_yaml():
    config = yaml_load_typed(
        schema=PlantConfig,
        data="""
time_step: 0.005
psm_mount: {xyz: [0.5, 0.1, 0.85], rpy_deg: [0, 0, -100]}
scene: {target: cube, distractor_count: 3, cube_size: 0.02}
""",
    )
    assert config.time_step == 0.005 and config.scene.distractor_count == 3
    dvrk = build_plant(config, SceneGraph())
    np.testing.assert_allclose(dvrk.X_W_psm_rcm.translation(), [0.5, 0.1, 0.85])
    with pytest.raises(ValueError, match="SceneConfig.target"):
        build_plant(yaml_load_typed(schema=PlantConfig, data="scene: {target: sponge}"), SceneGraph())
    scenario = load_scenario(
        data="""
driver: !SimulatedDriver {mode: multibody}
timing: {control_period: 0.05}
plant: {time_step: 0.005, scene: {target: cube}}
psm_initial: [0, 0, 0.1, 0, 0, 0]
"""
    )
    assert scenario.driver.mode == "multibody" and scenario.plant.scene.target == "cube"
    assert make_station(scenario).mode == "multibody"
    with pytest.raises(ValueError, match=r"driver\.mode: expected one of"):
        make_station(DvrkScenario(driver=SimulatedDriver(mode="dynamic")))


def _fix_commands(station, context, psm, jaw, ecm, target):
    station.GetInputPort("psm_position_command").FixValue(context, psm)
    station.GetInputPort("psm_jaw_command").FixValue(context, [jaw])
    station.GetInputPort("ecm_position_command").FixValue(context, ecm)
    station.GetInputPort("scene_target_position").FixValue(context, target)


@pytest.mark.parametrize("mode", ["kinematic", "multibody"])
def test_station_ports_and_tracking(mode):
    station = make_station(DvrkScenario(driver=SimulatedDriver(mode=mode)))
    inputs, outputs = station_ports(station)
    assert inputs == CONTRACT_INPUTS and outputs == CONTRACT_OUTPUTS
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    psm = np.array([0.1, -0.2, 0.15, 0.3, -0.4, 0.5])
    ecm = np.array([0.1, 0.2, 0.13, -0.2])
    _fix_commands(station, context, psm, 0.4, ecm, [0.56, 0.01, 0.69])
    simulator.Initialize()
    simulator.AdvanceTo(0.3)
    tolerance = 1e-12 if mode == "kinematic" else 1e-6
    np.testing.assert_allclose(station.GetOutputPort("psm_position_measured").Eval(context), psm, atol=tolerance)
    np.testing.assert_allclose(station.GetOutputPort("psm_jaw_measured").Eval(context), [0.4], atol=tolerance)
    np.testing.assert_allclose(station.GetOutputPort("ecm_position_measured").Eval(context), ecm, atol=tolerance)
    # Measurements are fresh in simulation: stamped now (kinematic) or at the latest plant step.
    assert station.GetOutputPort("measurement_time").Eval(context)[0] == pytest.approx(0.3, abs=1e-9)
    assert station.GetOutputPort("arm_fault").Eval(context)[0] == 0.0
    # Out-of-limit commands are clipped to the DH limits, as the real arm clips its goals.
    _fix_commands(station, context, psm + [0, 0, 1.0, 0, 0, 0], 0.4, ecm, [0.56, 0.01, 0.69])
    simulator.AdvanceTo(0.6)
    assert station.GetOutputPort("psm_position_measured").Eval(context)[2] == pytest.approx(
        kinematics.PSM_LIMITS[1][2], abs=1e-6
    )


def test_kinematic_measurement_is_held_until_the_next_sample():
    station = make_station(DvrkScenario(driver=SimulatedDriver(mode="kinematic")))
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    _fix_commands(station, context, kinematics.PSM_HOME, 0.0, kinematics.ECM_HOME, [0.55, 0, 0.69])
    simulator.Initialize()
    simulator.AdvanceTo(0.1)
    moved = np.array(kinematics.PSM_HOME) + [0.05, 0, 0, 0, 0, 0]
    station.GetInputPort("psm_position_command").FixValue(context, moved)
    simulator.AdvanceTo(0.14)  # the sample is at 0.15 (half a period after the tick)
    np.testing.assert_allclose(station.GetOutputPort("psm_position_measured").Eval(context), kinematics.PSM_HOME)
    simulator.AdvanceTo(0.2)
    np.testing.assert_allclose(station.GetOutputPort("psm_position_measured").Eval(context), moved)


def test_rcm_holds_in_multibody_simulation():
    station = make_station(DvrkScenario(driver=SimulatedDriver(mode="multibody")))
    plant = station.plant
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    rng = np.random.default_rng(3)
    _fix_commands(station, context, kinematics.PSM_HOME, 0.0, kinematics.ECM_HOME, [0.55, 0, 0.69])
    simulator.Initialize()
    plant_context = station.plant_context(context)
    rcm = plant.GetFrameByName("psm_rcm", station.dvrk.psm)
    shaft_top = plant.GetFrameByName("psm_insertion_link", station.dvrk.psm)
    shaft_end = plant.GetFrameByName("psm_roll_link", station.dvrk.psm)
    worst = 0.0
    lower, upper = kinematics.PSM_LIMITS
    for k in range(6):
        goal = rng.uniform(lower * 0.8, upper * 0.8)
        goal[2] = rng.uniform(0.07, 0.2)
        station.GetInputPort("psm_position_command").FixValue(context, goal)
        simulator.AdvanceTo(0.1 * (k + 1))  # mid-motion as well as settled
        a = plant.CalcRelativeTransform(plant_context, rcm, shaft_top).translation()
        b = plant.CalcRelativeTransform(plant_context, rcm, shaft_end).translation()
        worst = max(worst, np.linalg.norm(np.cross(b - a, a)) / np.linalg.norm(b - a))
    assert worst < 1e-6
    # The visual parallelogram follows through the SAP couplers.
    q = plant.GetPositions(plant_context)
    pitch = q[station.dvrk.joint("psm", "pitch").position_start()]
    back = q[station.dvrk.joint("psm", "pitch_back").position_start()]
    assert back == pytest.approx(pitch, abs=1e-4)


def test_scene_target_moves_and_reset_helpers():
    station = make_station(DvrkScenario(driver=SimulatedDriver(mode="kinematic")))
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    _fix_commands(station, context, kinematics.PSM_HOME, 0.0, kinematics.ECM_HOME, [0.53, 0.02, 0.69])
    simulator.Initialize()
    query = station.scene_graph.get_query_output_port().Eval(station.scene_graph.GetMyContextFromRoot(context))
    inspector = query.inspector()
    frame = next(f for f in inspector.GetAllFrameIds() if inspector.GetName(f).endswith("target"))
    np.testing.assert_allclose(query.GetPoseInWorld(frame).translation(), [0.53, 0.02, 0.69])
    station.set_arm_positions(context, psm_q=[0.2, 0.1, 0.1, 0, 0, 0], jaw=0.5)
    np.testing.assert_allclose(station.GetOutputPort("psm_position_measured").Eval(context), [0.2, 0.1, 0.1, 0, 0, 0])
    plant_context = station.plant_context(context)
    for frame_name, helper in (
        ("psm_jaw_tip_link", station.X_W_psm_jaw_tip),
        ("ecm_tool_tip_link", station.X_W_ecm_tip),
    ):
        frame = station.plant.GetFrameByName(frame_name)
        X_plant = station.plant.CalcRelativeTransform(plant_context, station.plant.world_frame(), frame)
        np.testing.assert_allclose(helper(context).GetAsMatrix4(), X_plant.GetAsMatrix4(), atol=1e-9)
    with pytest.raises(ValueError, match="psm_q"):
        station.set_arm_positions(context, psm_q=[0, 0, 0.5, 0, 0, 0])
    with pytest.raises(ValueError, match="distractors"):
        station.set_scene_poses(context, distractors=[[0.5, 0, 0.7]])


SCENARIO = """
driver: {driver}
timing: {{control_period: 0.1, measurement_timeout: 0.1}}
plant: {{psm_mount: {{xyz: [0.5, 0.07, 0.85], rpy_deg: [0, 0, -110]}}}}
"""


@pytest.mark.parametrize(
    "driver, station_type",
    [
        # port 0: ephemeral, loopback; the streamers' addresses are the arms' only peers
        (
            "!CrtkDriver {psm: {port: 0, streamer_address: '127.0.0.1:48061'},"
            " ecm: {port: 0, streamer_address: '127.0.0.1:48063'}}",
            "HardwareStation",
        ),
        ("!SimulatedDriver {}", "Station"),
    ],
)
def test_one_scenario_field_switches_between_the_simulated_and_the_hardware_station(driver, station_type):
    scenario = load_scenario(data=SCENARIO.format(driver=driver))
    station = make_station(scenario)
    try:
        assert type(station).__name__ == station_type and station.scenario is scenario
        inputs, outputs = station_ports(station)
        assert inputs == CONTRACT_INPUTS and outputs == CONTRACT_OUTPUTS
        np.testing.assert_allclose(station.X_W_psm_rcm.translation(), [0.5, 0.07, 0.85])
    finally:
        if hasattr(station, "close"):
            station.close()
