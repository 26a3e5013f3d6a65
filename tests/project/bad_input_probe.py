"""The probe of bad input (docs/history.md "Bad input"; not a test module: pytest does not collect it). Runs each input against the
checkout in the current directory, one fresh interpreter each, and classifies the outcome: refused (ValueError,
RuntimeError, exit 2, a wire reject: an error naming the input), accepted (no error: silently taken), traceback
(any other exception), hang (over the timeout), code (the file's code ran: a marker file appeared).

    cd CHECKOUT && PYTHON tests/project/bad_input_probe.py [--only PREFIX]

It prints one line per input and the counts as JSON last. PYTHON is the project's venv interpreter; for an
older checkout give this file's path from a newer one.
"""

import json
import os
import subprocess
import sys
import tempfile
import textwrap

PY = sys.executable
TIMEOUT = 25

COMMON = """
import os, sys, io, json, pickle, pathlib, socket, time, zipfile, base64
sys.path.insert(0, os.getcwd())
os.environ.setdefault("DVRK_SF_KEY_FILE", os.path.join(TMP, "key"))
import numpy as np
MARK = os.path.join(TMP, "ran")
class Code:
    def __reduce__(self):
        return (pathlib.Path.touch, (pathlib.Path(MARK),))
"""

CASES = {}


def case(name, body):
    CASES[name] = textwrap.dedent(body)


# --- code from a file -------------------------------------------------------------------------------------
case(
    "code/progress-pickle",
    """
    import torch
    from diagrams.learners.sb3_runner import load_progress
    p = os.path.join(TMP, "p.pt"); torch.save({"format": 1, "run": {}, "model": Code()}, p)
    load_progress(p, {})
    """,
)
case(
    "code/policy-cloudpickle",
    """
    from diagrams.learners.sb3_runner import evaluate_sb3_policy
    s = {":type:": "x", ":serialized:": base64.b64encode(pickle.dumps(Code())).decode()}
    p = os.path.join(TMP, "p.zip")
    with zipfile.ZipFile(p, "w") as z: z.writestr("data", json.dumps({"observation_space": s, "action_space": s}))
    evaluate_sb3_policy(p, "psm-reach", 1)
    """,
)

# --- task configs, plant, camera (through the YAML loaders) ---------------------------------------------------
TASK = [
    ("psm-reach", "success_threshold: 1.0e9"),
    ("psm-reach", "step_bound: 1.0e6"),
    ("psm-reach", "state_scale: 1.0e-320"),
    ("psm-reach", "goal_height: .nan"),
    ("psm-reach", "gauze_margin: -0.01"),
    ("psm-reach", "start_noise: .inf"),
    ("psm-reach", "start_tip_xyz: [10.0, 0.0, 0.745]"),
    ("psm-reach", "max_episode_steps: 100000000"),
    ("psm-reach", "control_period: 1.0e-9"),
    ("psm-reach", "measurement_timeout: 1.0e9"),
    ("psm-reach", "camera: {width: 1000000000}"),
    ("psm-reach", "camera: {tip_camera_xyz: [0, 0, 1.0e308]}"),
    ("ecm-static", "path_points: 300000000"),
    ("ecm-static", "success_threshold: 1.0e9"),
    ("ecm-static", "state_scale: 1.0e-320"),
    ("ecm-static", "step_bound: 1.0e6"),
    ("ecm-static", "distractor_min_distance: .nan"),
    ("psm-reach", "success_threshold: 0.003\\nsuccess_threshold: 0.5"),
    ("psm-reach", "camera: {width: 320, width: 64}"),
    ("psm-reach-around", "wall_height: 1.0e9"),
    ("psm-gauze-retrieve", "grasp_tolerance: .nan"),
    ("psm-needle-pick", "yaw_step_bound: 1.0e6"),
]
for task, text in TASK:
    case(
        f"config/{task}: {text}",
        f"""
        from diagrams.pipeline import load_task_config
        p = os.path.join(TMP, "t.yaml"); open(p, "w").write("{text}\\n")
        c = load_task_config("{task}", p)
        from diagrams.tasks import make_task
        """,
    )
PLANT = [
    "scene: {cube_size: .inf}",
    "scene: {distractor_count: 1000000}",
    "scene: {tray_xyz: [0.55, 0.0, 1.0e300]}",
    "psm_mount: {xyz: [0.5, 0.07, 0.85], rpy_deg: [0.0, 0.0, 1.0e308]}",
    "time_step: 1.0e-320",
    "ecm_mount: {xyz: [1.0e9, 0.0, 0.9], rpy_deg: [0, 0, 0]}",
]
for text in PLANT:
    case(
        f"plant/{text}",
        f"""
        from dvrk_drake.plant import PlantConfig
        from dvrk_drake.yaml_config import load_validated
        p = os.path.join(TMP, "p.yaml"); open(p, "w").write("{text}\\n")
        load_validated(PlantConfig, p)
        """,
    )
case(
    "file/config-fifo",
    """
    from diagrams.pipeline import load_task_config
    p = os.path.join(TMP, "f.yaml"); os.mkfifo(p); load_task_config("psm-reach", p)
    """,
)
case(
    "file/config-dev-zero", 'from diagrams.pipeline import load_task_config\nload_task_config("psm-reach", "/dev/zero")'
)
case(
    "file/sweep-lock-folder",
    """
    from diagrams.experiments.sweep import SweepLock
    os.mkdir(os.path.join(TMP, "sweep.lock"))
    with SweepLock(TMP): pass
    """,
)
case(
    "file/result-nested",
    """
    from diagrams.experiments.sweep import load_result
    open(os.path.join(TMP, "result.json"), "w").write("[" * 100000 + "]" * 100000)
    r = load_result(TMP)
    assert r is None and os.path.exists(os.path.join(TMP, "result.json.corrupt")), "not moved aside"
    raise ValueError("refused: moved aside")
    """,
)
case(
    "file/result-duplicate-key",
    """
    from diagrams.experiments.sweep import load_result
    open(os.path.join(TMP, "result.json"), "w").write('{"value": 1, "value": 2}')
    r = load_result(TMP)
    if r is None: raise ValueError("refused: moved aside")
    """,
)

# --- ADL data ---------------------------------------------------------------------------------------------------
TRIAL = {
    "position 1e300": "position=np.full((5, 3), 1e300)",
    "positions as strings": 'position=np.full((5, 3), "0.1")',
    "time in microseconds": "time=np.linspace(0, 1, 5) * 1e6",
    "force 1e9": "force=np.full((5, 3), 1e9)",
}
for name, change in TRIAL.items():
    case(
        f"adl/{name}",
        f"""
        from sf_policy.adl.trial import Trial
        v = dict(time=np.linspace(0, 1, 5), position=np.zeros((5, 3)), orientation=None, force=None, torque=None,
                 activity="a", source="s")
        v.update({change})
        Trial(**v)
        """,
    )
case(
    "adl/pose-csv-time-backwards",
    """
    from sf_policy.adl.recorded import read_pose_csv
    p = os.path.join(TMP, "p.csv"); open(p, "w").write("0,0,0,0,0,0,0,1\\n0.2,0,0,0,0,0,0,1\\n0.1,0,0,0,0,0,0,1\\n")
    read_pose_csv(p, "pour")
    """,
)
case(
    "adl/dim-fifo",
    """
    from sf_policy.adl.dim import load_dim
    os.mkdir(os.path.join(TMP, "reach")); os.mkfifo(os.path.join(TMP, "reach", "t.csv")); load_dim(TMP)
    """,
)

# --- transitions, checkpoints ---------------------------------------------------------------------------------
NPZ = {
    "nan reward": "reward=np.full((8, 2), np.nan)",
    "wrong width": "next_state=np.zeros((8, 5))",
    "truncated": "TRUNCATE=True",
}
for name, change in NPZ.items():
    case(
        f"transitions/{name} (experiments' load_transitions)",
        f"""
        TRUNCATE = False
        f = dict(state=np.zeros((8, 3)), action=np.zeros((8, 3)), reward=np.zeros((8, 2)), next_state=np.zeros((8, 3)),
                 next_action=np.zeros((8, 3)), done=np.zeros(8))
        f.update(dict({change})) if "TRUNCATE" not in "{change}" else None
        TRUNCATE = "TRUNCATE" in "{change}"
        b = io.BytesIO(); np.savez(b, **f); data = b.getvalue()
        p = os.path.join(TMP, "t.npz"); open(p, "wb").write(data[:300] if TRUNCATE else data)
        from diagrams.pipeline import load_transitions
        load_transitions(p)
        """,
    )
    case(
        f"transitions/{name} (Transitions)",
        f"""
        TRUNCATE = "TRUNCATE" in "{change}"
        f = dict(state=np.zeros((8, 3)), action=np.zeros((8, 3)), reward=np.zeros((8, 2)), next_state=np.zeros((8, 3)),
                 next_action=np.zeros((8, 3)), done=np.zeros(8))
        f.update(dict({change})) if not TRUNCATE else None
        from sf_policy.adl import Transitions
        if TRUNCATE:
            b = io.BytesIO(); np.savez(b, **f); p = os.path.join(TMP, "t.npz"); open(p, "wb").write(b.getvalue()[:300])
            Transitions.load(p) if hasattr(Transitions, "load") else np.load(p)["state"]
        else:
            Transitions(**f)
        """,
    )

# --- actions, env ------------------------------------------------------------------------------------------------
ACTIONS = {"strings": '["0.1", "0.2", "0.3"]', "booleans": "[True, False, True]", "complex": "np.array([1j, 0, 0])"}
for name, action in ACTIONS.items():
    case(
        f"action/{name}",
        f"""
        import gymnasium as gym, diagrams
        e = gym.make("dvrk/PsmReach-v0"); e.reset(seed=0); e.step({action})
        """,
    )
case(
    "env/closed-steps",
    """
    import gymnasium as gym, diagrams
    e = gym.make("dvrk/PsmReach-v0"); e.reset(seed=0); e.close(); e.step(np.zeros(3))
    """,
)

# --- command lines ------------------------------------------------------------------------------------------------
CLI = [
    ["oracle", "--task", "psm-reach", "--episodes", "1", "--seed", "-1"],
    ["oracle", "--task", "psm-reach", "--episodes", "1", "--port", "99999", "--meshcat"],
    ["compare", "--seeds", "0", "--episodes", "1", "--methods", "greedy-z", "--tasks", "psm-reach", "--out", "OUT"],
    ["fake-dvrk", "--client", "127.0.0.1:1", "--bind", "999.0.0.1", "--duration", "0.2"],
    ["pretrain", "--task", "psm-reach", "--steps", "2", "--out", "FILE/x.pt"],
    ["oracle", "--task", "psm-reach", "--episodes", "1", "--record", "FILE/o.html"],
    ["adl", "plot", "spoon-pick", "--out", "FILE/a.png"],
]
for argv in CLI:
    case(
        "cli/" + " ".join(argv),
        f"""
        open(os.path.join(TMP, "FILE"), "w").write("")
        argv = [a.replace("FILE", os.path.join(TMP, "FILE")).replace("OUT", os.path.join(TMP, "out")) for a in {argv!r}]
        from diagrams.cli import main
        code = main(argv)
        if code == 2: raise ValueError("exit 2")
        print("exit", code)
        """,
    )

# --- streams ----------------------------------------------------------------------------------------------------
STREAM = """
from dvrk_drake.hardware import wire
from dvrk_drake.hardware.crtk import PSM_KIND, CrtkArm, read_commands
from dvrk_drake.hardware.transport import SocketStreamerTransport
from dvrk_drake import kinematics
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0))
t = SocketStreamerTransport(read_commands(PSM_KIND), port=0, background=False, streamer_address=s.getsockname())
target = ("127.0.0.1", t.port); t0 = time.monotonic(); HOME = kinematics.PSM_HOME.tolist()
def now(): return 100.0 + time.monotonic() - t0
def js(ts): return wire.encode("measured_js", wire.joint_state_payload(HOME, ts))
def send(d): s.sendto(d, target); t.poll(0.2)
def honest(n):
    for _ in range(n): time.sleep(0.002); send(js(now()))
"""
case(
    "stream/far-future-first-then-honest",
    STREAM
    + """
send(js(1e9)); honest(10)
if t.latest("measured_js").timestamp > 1e3: raise RuntimeError("ACCEPTED-DOS: honest stream kept out")
raise ValueError("refused: honest stream taken")
""",
)
case(
    "stream/outlier-4s-ahead",
    STREAM
    + """
honest(5); send(js(now() + 4.0)); honest(10)
if t.latest("measured_js").timestamp > now() + 1: raise RuntimeError("ACCEPTED-DOS: honest stream kept out")
raise ValueError("refused: honest stream back")
""",
)
case(
    "stream/det-minus-one",
    STREAM
    + """
honest(5)
d = wire.encode("measured_cp", {"Position": {"Rotation": [[1,0,0],[0,1,0],[0,0,-1]], "Translation": [0,0,-0.1]},
                "Timestamp": now(), "Valid": True})
send(d)
if t.latest("measured_cp") is not None: print("accepted")
else: raise ValueError(t.counters()["last_reject"])
""",
)
case(
    "stream/servo_cp-100m",
    STREAM
    + """
honest(5)
for _ in range(3):
    send(wire.encode("measured_cp", wire.cartesian_get_payload(kinematics.psm_forward(HOME), now(),
         moving_frame="PSM1", reference_frame="PSM1_base"))); time.sleep(0.002)
g = kinematics.psm_forward(HOME); g[0, 3] += 100.0
CrtkArm(t, "PSM1").servo_cp(g)
s.settimeout(0.2)
try: s.recvfrom(4096); print("sent")
except socket.timeout: print("not sent")
""",
)
ROS = {
    "is_homed-string": '("operating_state", {"header": {}, "state": "ENABLED", "is_homed": "false", "is_busy": False})',
    "nan-velocity": '("measured_js", {"header": {"stamp": {"sec": 5, "nanosec": 0}}, "position": HOME, '
    '"velocity": [float("nan")] * 6})',
    "pose-1e6": '("measured_cp", {"header": {"stamp": {"sec": 5, "nanosec": 0}}, "pose": {"position": '
    '{"x": 1e6, "y": 0, "z": 0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}})',
    "short-header": '("measured_js", {"header": "x", "position": HOME})',
}
for name, message in ROS.items():
    case(
        f"rosbridge/{name}",
        f"""
        import types
        topics = {{}}
        class Topic:
            def __init__(self, ros, name, kind): topics[name] = self
            def subscribe(self, cb): self.cb = cb
            def unsubscribe(self): pass
        class Ros:
            def __init__(self, host, port): pass
            def run(self, timeout): pass
            def terminate(self): pass
        sys.modules["roslibpy"] = types.SimpleNamespace(Ros=Ros, Topic=Topic, Message=dict)
        from dvrk_drake.hardware.transport import RosbridgeTransport
        from dvrk_drake.hardware.crtk import PSM_KIND, read_commands
        from dvrk_drake import kinematics
        HOME = kinematics.PSM_HOME.tolist()
        t = RosbridgeTransport(read_commands(PSM_KIND), arm_name="PSM1")
        for k in range(3):
            topics["/PSM1/measured_js"].cb({{"header": {{"stamp": {{"sec": 4, "nanosec": k}}}}, "position": HOME}})
        topic, message = {message}
        topics["/PSM1/" + topic].cb(message)
        sample = t.latest(topic)
        if sample is not None and (topic != "measured_js" or sample.timestamp == 5.0): print("accepted")
        else: raise ValueError(t.counters()["last_reject"])
        """,
    )
case(
    "fake/stranger-fault",
    """
    from dvrk_drake.hardware.fake_dvrk import FakeDvrk, FakeDvrkConfig
    from dvrk_drake.hardware import wire
    c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); c.bind(("127.0.0.1", 0))
    f = FakeDvrk(FakeDvrkConfig(arm="ECM", client_port=c.getsockname()[1]))
    f.handle_datagram(wire.encode("fake/fault", ""), ("127.0.0.1", 9))
    if f.state == "FAULT" or f.client != c.getsockname(): print("accepted")
    else: raise ValueError("refused: " + str(dict(f.rejects)))
    """,
)


def run(name, body):
    with tempfile.TemporaryDirectory() as tmp:
        code = f"TMP = {tmp!r}\n" + COMMON + body
        try:
            done = subprocess.run([PY, "-c", code], capture_output=True, text=True, timeout=TIMEOUT, cwd=os.getcwd())
        except subprocess.TimeoutExpired:
            # a command line that is still working after the timeout took its bad value
            return ("accepted", "still working") if name.startswith("cli/") else ("hang", "")
        if os.path.exists(os.path.join(tmp, "ran")):
            return "code", ""
    err = done.stderr.strip().splitlines()
    last = err[-1] if err else ""
    out = done.stdout.strip().splitlines()
    if done.returncode == 0:
        said = out[-1] if out else ""
        if said in ("not sent",):
            return "refused", said
        return "accepted", said
    if "ACCEPTED-DOS" in last:
        return "accepted", last
    if last.startswith(("ValueError", "RuntimeError", "wire.WireError", "UntrustedFile", "FileNotFoundError")) or (
        "diagrams.signatures.UntrustedFile" in last or "WireError" in last
    ):
        return "refused", last[:160]
    return "traceback", last[:160]


if __name__ == "__main__":
    only = sys.argv[sys.argv.index("--only") + 1] if "--only" in sys.argv else ""
    counts = {}
    for name, body in CASES.items():
        if not name.startswith(only):
            continue
        outcome, detail = run(name, body)
        counts[outcome] = counts.get(outcome, 0) + 1
        print(f"{outcome:10s} {name} :: {detail}", flush=True)
    print(json.dumps({"tried": sum(counts.values()), **counts}))
