"""The real-world tasks (paper C.3) against fake dVRK arms in separate processes, over real UDP sockets on
loopback, in real time: the PSM reach-then-grasp protocol, ECM localisation through a closed-loop synthetic
camera and through a video file, a forced FAULT, Ctrl-C, and the `dvrk-sf real` configuration errors."""

import dataclasses
import json
import pathlib

import cv2
import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageRgba8U

from diagrams.cli import main as cli_main
from diagrams.real import (
    EcmLocalizeOptions,
    PsmGraspOptions,
    RealConfig,
    RealRun,
    gauze_position_from_image,
    load_real_config,
    read_run_log,
)
from dvrk_drake import kinematics
from dvrk_drake.camera import CameraConfig, CameraModel
from dvrk_drake.scenario import CrtkDriver, DvrkScenario, VideoSource
from tests.dvrk_drake.fake_rig import crtk_scenario, fake_at_home, free_udp_port, start_fake

pytestmark = pytest.mark.realtime  # against a fake dVRK on the wall clock

REPO = pathlib.Path(__file__).resolve().parents[2]
WIDTH, HEIGHT = 320, 240


class Prompts:
    """Answers every operator prompt with '' (accept) and keeps the messages."""

    def __init__(self):
        self.messages = []

    def __call__(self, message):
        self.messages.append(message)
        return ""


def _start_fakes(run, extra=()):
    return [start_fake(run.config.scenario, label, port, extra) for label, port in run.ports.items()]


def _psm_config(**grasp) -> RealConfig:
    options = dict(gauze_count=2, attempts=1, max_steps=60)
    options.update(grasp)
    return RealConfig(scenario=crtk_scenario(), psm_grasp=PsmGraspOptions(**options), fsync=False)


def _run(config, task, run_dir, **kwargs):
    run = RealRun(config, task, run_dir, **kwargs)
    fakes = _start_fakes(run)
    try:
        summary = run.run()
    finally:
        fake_summaries = [fake.stop() for fake in fakes]
    return summary, fake_summaries, read_run_log(pathlib.Path(run_dir) / "log.jsonl")


def test_psm_reach_then_grasp_protocol_reaches_opens_and_closes_the_jaw(tmp_path):
    prompts = Prompts()
    config = _psm_config()
    summary, (fake,), records = _run(config, "psm-reach-grasp", tmp_path, prompt=prompts)
    assert summary["status"] == "completed", summary
    assert summary["attempts_done"] == 2 and summary["success_rate"] == 1.0, summary
    assert all(d < 0.003 for row in summary["final_distance_m"] for d in row)
    assert [m.split(" with")[0] for m in prompts.messages] == ["Place gauze 1/2", "Place gauze 2/2"]
    grasps = [r for r in records if r["event"] == "grasp"]
    assert len(grasps) == 2 and all(g["opened"] and g["closed"] for g in grasps)
    jaw_goals = [r["payload"]["Goal"][0] for r in records if r["event"] == "command" and r["command"] == "jaw/servo_jp"]
    o = config.psm_grasp
    assert max(jaw_goals) == pytest.approx(o.jaw_open) and min(jaw_goals) == pytest.approx(o.jaw_closed)
    # The jaw closed at the gauze: every grasp_close step keeps the tip within the threshold.
    close_steps = [r for r in records if r["event"] == "step" and r["phase"] == "grasp_close"]
    gauze = {r["gauze_index"]: np.array(r["gauze"]) for r in records if r["event"] == "attempt_start"}
    assert close_steps and all(
        np.linalg.norm(np.array(r["jaw_tip"]) - gauze[r["gauze_index"]]) < 0.003 for r in close_steps
    )
    assert sum(r["event"] == "command" and r["command"] == "servo_jp" for r in records) > 100
    assert any(r["event"] == "intervention" for r in records), "the safety filter's step caps are logged"
    assert records[0]["event"] == "run_start" and records[-1]["event"] == "run_end"
    assert fake["state"] == "ENABLED" and fake["tracking_faults"] == 0
    assert fake["jaw"] == pytest.approx(o.jaw_open, abs=0.01), "released after the last grasp"
    figure = pathlib.Path(summary["figures"][0])
    assert figure.name == "fig9_psm_grasp.png" and figure.stat().st_size > 5000
    assert json.loads((tmp_path / "summary.json").read_text())["success_rate"] == 1.0


def test_forced_fault_is_logged_and_the_commands_are_held(tmp_path):
    fakes = []

    def fault_at_step_three(record):
        if record["phase"] == "policy" and record["step"] == 3:
            fakes[0].signal_fault()

    run = RealRun(
        _psm_config(gauze_count=1), "psm-reach-grasp", tmp_path, prompt=Prompts(), on_step=fault_at_step_three
    )
    fakes.extend(_start_fakes(run))
    try:
        summary = run.run()
    finally:
        fake = fakes[0].stop()
    records = read_run_log(tmp_path / "log.jsonl")
    assert summary["status"] == "fault" and fake["state"] == "FAULT", summary
    assert fake["tracking_faults"] == 0 and fake["fault_reasons"] == ["forced by signal"]
    (fault_index,) = [i for i, r in enumerate(records) if r["event"] == "fault"]
    fault = records[fault_index]
    assert fault["arms"] == {"PSM1": "FAULT"} and len(fault["psm_q"]) == 6
    assert fault["station_interventions"]["psm"]["held_not_ready"] > 0
    states = [r["state"] for r in records[:fault_index] if r["event"] == "operating_state"]
    assert states[-1] == "FAULT"
    after = records[fault_index + 1 :]
    assert not any(r["event"] == "command" and r["command"] in ("servo_jp", "jaw/servo_jp") for r in after)
    assert any(r["event"] == "command" and r["command"] == "hold" for r in after)
    assert any(r["event"] == "hold_sent" for r in after)


def test_ctrl_c_holds_the_arms_and_ends_the_run(tmp_path):
    def interrupt(record):
        if record["step"] == 2:
            raise KeyboardInterrupt

    answers = iter(["not a position", "0.55, 0.01"])  # the operator types the gauze centre, the second time right
    config = _psm_config(gauze_count=1, gauze_source="operator")
    summary, (fake,), records = _run(
        config, "psm-reach-grasp", tmp_path, prompt=lambda message: next(answers), on_step=interrupt
    )
    assert summary["status"] == "interrupted"
    assert [r["event"] for r in records if r["event"].startswith("prompt")] == [
        "prompt",
        "prompt_answer",
        "prompt_rejected",
        "prompt",
        "prompt_answer",
    ]
    (start,) = [r for r in records if r["event"] == "attempt_start"]
    assert start["gauze"] == pytest.approx([0.55, 0.01, config.psm_grasp.gauze_z])
    assert any(r["event"] == "command" and r["command"] == "hold" for r in records)
    assert records[-1]["event"] == "run_end" and records[-1]["status"] == "interrupted"
    assert fake["state"] == "ENABLED" and fake["tracking_faults"] == 0


def test_sf_gpi_policy_from_a_checkpoint_drives_the_real_psm_task(tmp_path):
    from diagrams.pipeline import PretrainRequest, pretrain_checkpoint

    checkpoint = tmp_path / "psm.pt"
    pretrain_checkpoint(
        PretrainRequest(task="psm-reach", skills=("spoon-pick",), steps=20, builtin_trials=4), checkpoint, resume=False
    )
    config = _psm_config(gauze_count=1, max_steps=8)
    config.policy = dataclasses.replace(config.policy, kind="sf-gpi", checkpoint="psm.pt")
    summary, (fake,), records = _run(config, "psm-reach-grasp", tmp_path / "run", prompt=Prompts(), config_dir=tmp_path)
    assert summary["status"] == "completed" and summary["policy"] == "sf-gpi", summary
    (policy,) = [r for r in records if r["event"] == "policy"]
    assert policy["checkpoint"] == str(checkpoint) and policy["learn_online"]
    actions = np.array([r["action"] for r in records if r["event"] == "step" and r["phase"] == "policy"])
    bound = config.psm_grasp.step_bound
    assert len(actions) >= 1 and np.all(np.abs(actions) <= bound + 1e-12) and np.any(actions != 0)
    assert fake["tracking_faults"] == 0


# ----------------------------------------------------------------------------------------------
# ECM


def _camera_pose(station, ecm_q):
    return (
        station.X_W_ecm_rcm.GetAsMatrix4()
        @ kinematics.ecm_forward(np.asarray(ecm_q, float))
        @ station.camera_model.X_ecmtip_camera.GetAsMatrix4()
    )


def _draw_gauze(uv, radius=12):
    frame = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    frame[:] = (120, 60, 70)  # reddish tissue (RGB)
    if np.all(np.isfinite(uv)):
        cv2.circle(
            frame,
            (int(round(uv[0] * 16)), int(round(uv[1] * 16))),
            radius * 16,
            (235, 235, 240),
            -1,
            cv2.LINE_AA,
            shift=4,
        )
    return frame


class SyntheticGauzeCamera(LeafSystem):
    """The ECM camera looking at a gauze pad fixed in the world: a white disc drawn where the camera model
    projects it at the measured ECM joints (so the image answers the ECM's motion)."""

    def __init__(self, station, gauze_W):
        super().__init__()
        self.station, self.gauze_W = station, np.asarray(gauze_W, float)
        self.DeclareVectorInputPort("ecm_position_measured", 4)
        self.DeclareAbstractOutputPort("camera_rgb", lambda: AbstractValue.Make(ImageRgba8U(WIDTH, HEIGHT)), self._calc)

    def _calc(self, context, output):
        q = self.get_input_port().Eval(context)
        uv = (
            self.station.camera_model.project(self.gauze_W, _camera_pose(self.station, q))
            if np.all(np.isfinite(q))
            else np.full(2, np.nan)
        )
        image = ImageRgba8U(WIDTH, HEIGHT)
        image.mutable_data[:, :, :3] = _draw_gauze(uv)
        image.mutable_data[:, :, 3] = 255
        output.set_value(image)


def _ecm_config(video=None, **options) -> RealConfig:
    """The ECM alone; with `video` (a file) the station's camera reads it, else a camera_factory must."""
    localize = dict(trials=2, max_steps=40, start_offset=0.05)
    localize.update(options)
    camera = CameraConfig(enabled=video is not None, width=WIDTH, height=HEIGHT)
    scenario = crtk_scenario(psm=False, ecm=True, camera=camera, video=VideoSource(source=video or "0", period=0.1))
    return RealConfig(scenario=scenario, ecm_localize=EcmLocalizeOptions(**localize), fsync=False)


def test_ecm_localize_centres_the_gauze_seen_by_a_synthetic_camera(tmp_path):
    def camera_factory(station):
        centre = station.camera_model.image_centre
        gauze = station.camera_model.back_project_to_plane(
            centre + np.array([45.0, -30.0]), _camera_pose(station, kinematics.ECM_HOME), 0.676
        )
        return SyntheticGauzeCamera(station, gauze)

    prompts = Prompts()
    # A tighter threshold than the paper's 25 px, so that the loop must really converge.
    summary, (fake,), records = _run(
        _ecm_config(success_threshold=4.0), "ecm-localize", tmp_path, prompt=prompts, camera_factory=camera_factory
    )
    assert summary["status"] == "completed", summary
    assert summary["successes"] == 2 and summary["trials_done"] == 2, summary
    trials = [r for r in records if r["event"] == "trial"]
    starts = [r for r in records if r["event"] == "trial_start"]
    assert all(s["distance"] > 20 for s in starts), "each trial starts with the gauze off-centre"
    assert all(t["final_distance"] < 4.0 and t["steps"] > 1 for t in trials)
    assert len(prompts.messages) == 2 and "Trial 1/2" in prompts.messages[0]
    assert any(r["event"] == "command" and r["command"] == "servo_jp" and r["arm"] == "ECM" for r in records)
    assert fake["state"] == "ENABLED" and fake["tracking_faults"] == 0
    assert pathlib.Path(summary["figures"][0]).name == "fig10_ecm_localize.png"


def test_ecm_localize_reads_a_video_file_through_the_station_camera(tmp_path):
    video = str(tmp_path / "scope.avi")
    writer = cv2.VideoWriter(video, cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (WIDTH, HEIGHT))
    assert writer.isOpened()
    for k in range(40):  # a gauze drifting towards the image centre
        writer.write(cv2.cvtColor(_draw_gauze((250.0 - 2.0 * k, 60.0 + 1.5 * k)), cv2.COLOR_RGB2BGR))
    writer.release()
    summary, (fake,), records = _run(
        _ecm_config(video, trials=1, max_steps=8, start_offset=0.0), "ecm-localize", tmp_path / "run", prompt=Prompts()
    )
    assert summary["status"] == "completed" and summary["trials_done"] == 1, summary
    steps = [r for r in records if r["event"] == "step"]
    assert len(steps) == 8 and all(r["in_view"] for r in steps)
    observed = np.array([r["observation"][-2:] for r in steps])
    assert np.all(np.diff(observed[:, 0]) < 0), "the centroid follows the video, frame by frame"
    assert abs(observed[0, 0] - 248.0) < 3.0
    assert fake["tracking_faults"] == 0


class SyntheticToolCamera(LeafSystem):
    """A blue label on a tool tip that an 'operator' moves on a circle on the table (world), seen by the camera
    model at the measured ECM joints."""

    def __init__(self, station, centre_W, radius=0.01, speed=1.5):
        super().__init__()
        self.station, self.centre_W, self.radius, self.speed = station, np.asarray(centre_W, float), radius, speed
        self.DeclareVectorInputPort("ecm_position_measured", 4)
        self.DeclareAbstractOutputPort("camera_rgb", lambda: AbstractValue.Make(ImageRgba8U(WIDTH, HEIGHT)), self._calc)

    def _calc(self, context, output):
        angle = self.speed * context.get_time()
        tip = self.centre_W + self.radius * np.array([np.cos(angle), np.sin(angle), 0.0])
        uv = self.station.camera_model.project(tip, _camera_pose(self.station, self.get_input_port().Eval(context)))
        frame = np.full((HEIGHT, WIDTH, 3), (120, 60, 70), np.uint8)  # reddish tissue (RGB)
        cv2.circle(frame, (int(round(uv[0])), int(round(uv[1]))), 7, (20, 60, 200), -1)  # RGB blue
        image = ImageRgba8U(WIDTH, HEIGHT)
        image.mutable_data[:, :, :3] = frame
        image.mutable_data[:, :, 3] = 255
        output.set_value(image)


def test_ecm_tracks_a_moving_tool_label_and_reports_the_normalised_distance_per_frame(tmp_path):
    def camera_factory(station):
        centre = station.camera_model.back_project_to_plane(
            station.camera_model.image_centre, _camera_pose(station, kinematics.ECM_HOME), 0.676
        )
        return SyntheticToolCamera(station, centre)

    config = _ecm_config()
    config.ecm_track = dataclasses.replace(config.ecm_track, runs=1, steps=15, prompt_each_trial=False)
    summary, (fake,), records = _run(
        config, "ecm-track-tool", tmp_path, prompt=Prompts(), camera_factory=camera_factory
    )
    assert summary["status"] == "completed" and summary["trials_done"] == 1, summary
    steps = [r for r in records if r["event"] == "step"]
    assert len(steps) == 15 and all(r["in_view"] for r in steps)
    per_frame = [np.linalg.norm(r["normalised_error"]) for r in steps]
    assert summary["mean_normalised_distance_per_run"][0] == pytest.approx(np.mean(per_frame))
    assert summary["score"][0] > 0.5, "the label stays within 25 px most of the time"
    ecm_yaw = [r["ecm_q"][0] for r in steps]
    assert np.ptp(ecm_yaw) > 0.02, "the ECM follows the tool"
    assert pathlib.Path(summary["figures"][0]).name == "fig11_ecm_track_tool.png"
    assert fake["tracking_faults"] == 0


def test_psm_grasp_with_the_gauze_measured_by_the_ecm_camera(tmp_path):
    gauze = np.array([0.55, 0.02, PsmGraspOptions().gauze_z])
    camera = CameraModel(CameraConfig(width=WIDTH, height=HEIGHT))
    X_W_camera = (
        DvrkScenario().plant.ecm_mount.transform().GetAsMatrix4()
        @ kinematics.ecm_forward(kinematics.ECM_HOME)
        @ camera.X_ecmtip_camera.GetAsMatrix4()
    )
    video = str(tmp_path / "scope.avi")
    writer = cv2.VideoWriter(video, cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (WIDTH, HEIGHT))
    frame = cv2.cvtColor(_draw_gauze(camera.project(gauze, X_W_camera)), cv2.COLOR_RGB2BGR)
    for _ in range(100):  # 10 s of a still scene: longer than the run
        writer.write(frame)
    writer.release()
    config = _psm_config(gauze_count=1, gauze_source="camera")
    config.scenario = crtk_scenario(
        ecm=True,
        camera=CameraConfig(enabled=True, width=WIDTH, height=HEIGHT),
        video=VideoSource(source=video, period=0.1),
    )
    prompts = Prompts()
    summary, fakes, records = _run(config, "psm-reach-grasp", tmp_path / "run", prompt=prompts)
    assert summary["status"] == "completed" and summary["success_rate"] == 1.0, summary
    assert "in the camera's view" in prompts.messages[0]
    (start,) = [r for r in records if r["event"] == "attempt_start"]
    assert np.linalg.norm(np.array(start["gauze"]) - gauze) < 1e-3, (start["gauze"], gauze)
    ecm_goals = np.array(
        [
            r["payload"]["Goal"]
            for r in records
            if r["event"] == "command" and r["arm"] == "ECM" and r["command"] == "servo_jp"
        ]
    )
    np.testing.assert_allclose(ecm_goals, np.tile(kinematics.ECM_HOME, (len(ecm_goals), 1)), atol=1e-12)
    assert [f["tracking_faults"] for f in fakes] == [0, 0]


def test_gauze_position_from_the_image_inverts_the_camera_model():
    from pydrake.math import RigidTransform, RollPitchYaw

    camera = CameraModel(CameraConfig(width=WIDTH, height=HEIGHT))
    X_W_rcm = RigidTransform(RollPitchYaw(np.radians([-30.0, 0.0, 90.0])), [0.415, 0.0, 0.916])
    ecm_q = np.array([0.05, -0.03, 0.12, 0.0])
    X_W_camera = X_W_rcm.GetAsMatrix4() @ kinematics.ecm_forward(ecm_q) @ camera.X_ecmtip_camera.GetAsMatrix4()
    gauze = np.array([0.56, 0.01, 0.6823])
    image = _draw_gauze(camera.project(gauze, X_W_camera))
    estimate = gauze_position_from_image(image, ecm_q, X_W_rcm, camera, plane_z=gauze[2])
    assert np.linalg.norm(estimate - gauze) < 5e-4
    with pytest.raises(ValueError, match="no gauze found"):
        gauze_position_from_image(np.zeros((HEIGHT, WIDTH, 3), np.uint8), ecm_q, X_W_rcm, camera, gauze[2])


# ----------------------------------------------------------------------------------------------
# configuration and command line


def test_example_config_loads_and_points_at_loopback():
    config = load_real_config(REPO / "docs" / "lab.example.yaml")
    assert isinstance(config.scenario.driver, CrtkDriver) and config.scenario.driver.bind_address == "127.0.0.1"
    assert (config.scenario.driver.psm.port, config.scenario.driver.ecm.port) == (48051, 48053)


@pytest.mark.parametrize(
    "text, field",
    [
        ("scenario: {driver: !CrtkDriver {psm: {prot: 48051}}}\n", "scenario.driver.psm.prot"),
        ("psm_grasp: {attempts: six}\n", "psm_grasp.attempts"),
        ("policy: {kind: sf-gpi}\n", "policy.checkpoint"),
        ("ecm_localize: {success_threshold: -1}\n", "ecm_localize.success_threshold"),
        ("policy: {kind: sf-gpi, checkpoint: missing.pt}\n", "policy.checkpoint"),
    ],
)
def test_real_command_names_the_bad_field(tmp_path, capsys, text, field):
    path = tmp_path / "lab.yaml"
    rig = "scenario: {driver: !CrtkDriver {psm: {streamer_address: '127.0.0.1:48061'}, ecm: {enabled: false}}}\n"
    path.write_text(text if text.startswith("scenario") else rig + text)
    assert cli_main(["real", "--config", str(path), "psm-reach-grasp", "--out", str(tmp_path / "run")]) == 2
    error = capsys.readouterr().err
    assert field in error and str(path) in error, error
    assert not (tmp_path / "run").exists(), "nothing started on a bad config"


def test_real_command_runs_ecm_localize_end_to_end_on_a_fake_ecm(tmp_path, capsys):
    video = str(tmp_path / "scope.avi")
    writer = cv2.VideoWriter(video, cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (WIDTH, HEIGHT))
    for k in range(20):
        writer.write(cv2.cvtColor(_draw_gauze((200.0, 90.0)), cv2.COLOR_RGB2BGR))
    writer.release()
    port, streamer = free_udp_port(), free_udp_port()
    config = tmp_path / "lab.yaml"
    config.write_text(f"""
scenario:
  driver: !CrtkDriver
    psm: {{enabled: false}}
    ecm: {{name: ECM, port: {port}, streamer_address: "127.0.0.1:{streamer}"}}
    video: {{source: "{video}", period: 0.1}}
  camera: {{enabled: true, width: {WIDTH}, height: {HEIGHT}}}
ecm_localize: {{trials: 1, max_steps: 5, start_offset: 0.0, prompt_each_trial: false}}
fsync: false
""")
    out = tmp_path / "run"
    with fake_at_home("ECM", port, streamer) as fake:
        code = cli_main(["real", "--config", str(config), "ecm-localize", "--out", str(out), "--seed", "3"])
    assert code == 0, capsys.readouterr()
    assert fake.summary["tracking_faults"] == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["seed"] == 3 and summary["steps"] == [5]
    records = read_run_log(out / "log.jsonl")
    assert sum(r["event"] == "step" for r in records) == 5
    assert (out / "fig10_ecm_localize.png").stat().st_size > 5000
    assert "completed" in capsys.readouterr().out


def test_one_scenario_file_runs_the_real_task_on_the_fake_dvrk_and_in_simulation_by_its_driver(
    tmp_path, capsys, monkeypatch
):
    monkeypatch.setattr("builtins.input", lambda prompt="": "")  # the operator accepts every planned position
    port = free_udp_port()
    streamer = free_udp_port()
    crtk = (
        f"!CrtkDriver {{psm: {{name: PSM1, port: {port}, streamer_address: '127.0.0.1:{streamer}'}}, "
        "ecm: {enabled: false}}"
    )
    text = """
scenario:
  driver: {driver}
  timing: {{control_period: 0.1, measurement_timeout: 0.1}}
psm_grasp: {{gauze_count: 1, attempts: 1, max_steps: 60}}
seed: 4
fsync: false
"""
    hardware, simulated = tmp_path / "rig.yaml", tmp_path / "sim.yaml"
    hardware.write_text(text.format(driver=crtk))
    simulated.write_text(text.format(driver="!SimulatedDriver {}"))  # the one field changed
    with fake_at_home("PSM1", port, streamer) as fake:
        assert cli_main(["real", "--config", str(hardware), "psm-reach-grasp", "--out", str(tmp_path / "hw")]) == 0
    assert fake.summary["tracking_faults"] == 0
    assert cli_main(["real", "--config", str(simulated), "psm-reach-grasp", "--out", str(tmp_path / "sim")]) == 0
    runs = {}
    for name in ("hw", "sim"):
        summary = json.loads((tmp_path / name / "summary.json").read_text())
        records = read_run_log(tmp_path / name / "log.jsonl")
        assert summary["status"] == "completed" and summary["attempts_done"] == 1, summary
        assert summary["success_rate"] == 1.0 and summary["final_distance_m"][0][0] < 0.003, summary
        runs[name] = (summary, records)
    hw_records, sim_records = runs["hw"][1], runs["sim"][1]
    # The same protocol and seed: the same planned gauze; only the hardware run sends commands.
    assert runs["hw"][0]["gauze_positions"] == runs["sim"][0]["gauze_positions"]
    assert sum(r["event"] == "command" and r["command"] == "servo_jp" for r in hw_records) > 50
    assert not any(r["event"] == "command" for r in sim_records)
    assert [r["phase"] for r in sim_records if r["event"] == "step"][-1] == "release"


def test_a_run_log_is_read_bounded_keeping_the_records_before_a_torn_last_write(tmp_path):
    path = tmp_path / "log.jsonl"
    path.write_text('{"event": "start"}\n{"event": "tick", "st')  # killed mid-write
    assert read_run_log(path) == [{"event": "start"}]
    path.write_text('{"event": "start"}\nnot json\n{"event": "end"}\n')
    with pytest.raises(ValueError, match="line 2 is not a JSON record"):
        read_run_log(path)
    with pytest.raises(ValueError, match="regular file"):
        read_run_log("/dev/zero")
