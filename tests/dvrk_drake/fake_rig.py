"""The fake-dVRK rig the hardware tests share (a plain module, not a test file): a loopback scenario with
pinned streamer ports, clients pinned to them, fake arms started at home, and the station's port contract
with the constant sources that fill the inputs a test leaves unused. Import it as `tests.dvrk_drake.fake_rig`."""

import socket

import numpy as np
from pydrake.systems.framework import LeafSystem, PortDataType
from pydrake.systems.primitives import ConstantVectorSource

from dvrk_drake import kinematics
from dvrk_drake.hardware.crtk import CrtkArm
from dvrk_drake.hardware.fake_dvrk import FakeDvrkProcess
from dvrk_drake.plant import PlantConfig, Psm2MountConfig
from dvrk_drake.scenario import ArmConnection, CrtkDriver, DvrkScenario, Psm2Connection

# The station contract (docs/contracts.md), the same for the simulated and the hardware station.
CONTRACT_INPUTS = {
    "psm_position_command": 6,
    "psm_jaw_command": 1,
    "ecm_position_command": 4,
    "scene_target_position": 3,
}
CONTRACT_OUTPUTS = {
    "psm_position_measured": 6,
    "psm_jaw_measured": 1,
    "ecm_position_measured": 4,
    "measurement_time": 1,
    "arm_fault": 1,
    # The tool pose, CRTK's measured_cp (world) and local/measured_cp (RCM frame): abstract RigidTransforms.
    "psm_measured_cp": "RigidTransform",
    "psm_local_measured_cp": "RigidTransform",
}
# What a station with a PSM2 adds to the contract: PSM1's ports with psm2 for psm.
PSM2_INPUTS = {"psm2_position_command": 6, "psm2_jaw_command": 1}
PSM2_OUTPUTS = {
    "psm2_position_measured": 6,
    "psm2_jaw_measured": 1,
    "psm2_measured_cp": "RigidTransform",
    "psm2_local_measured_cp": "RigidTransform",
}


def station_ports(system) -> tuple[dict, dict]:
    """(inputs, outputs) of a station by name: a vector port's size, or the type an abstract port holds."""

    def size(port):
        if port.get_data_type() == PortDataType.kVectorValued:
            return port.size()
        return type(port.Allocate().get_value()).__name__

    inputs = {
        system.get_input_port(i).get_name(): size(system.get_input_port(i)) for i in range(system.num_input_ports())
    }
    outputs = {
        system.get_output_port(i).get_name(): size(system.get_output_port(i)) for i in range(system.num_output_ports())
    }
    return inputs, outputs


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def crtk_scenario(
    psm: bool = True, ecm: bool = False, timing=None, camera=None, psm2: bool = False, **driver
) -> DvrkScenario:
    """A hardware scenario on loopback: ephemeral client ports (the fakes send to the ports the clients
    bound) and, per enabled arm, a free port its fake will stream from (the arm's only peer); with `psm2`
    also a PSM2 at SurRoL's bimanual mount."""
    extra = {"timing": timing} if timing is not None else {}
    if camera is not None:
        extra["camera"] = camera

    def arm(name, enabled, kind=ArmConnection):
        return kind(
            name=name, port=0, enabled=enabled, streamer_address=f"127.0.0.1:{free_udp_port()}" if enabled else ""
        )

    if psm2:
        driver["psm2"] = arm("PSM2", True, Psm2Connection)
        extra["plant"] = PlantConfig(psm2_mount=Psm2MountConfig())
    return DvrkScenario(driver=CrtkDriver(psm=arm("PSM1", psm), ecm=arm("ECM", ecm), **driver), **extra)


def streamer_port(scenario: DvrkScenario, label: str) -> int:
    return int(getattr(scenario.driver, label).streamer_address.rsplit(":", 1)[1])


def pinned_client(scenario: DvrkScenario, label: str = "psm") -> CrtkArm:
    """A CRTK client on an ephemeral port that talks to the scenario's streamer of `label` only."""
    return CrtkArm.socket_streamer(
        getattr(scenario.driver, label).name, port=0, streamer_address=("127.0.0.1", streamer_port(scenario, label))
    )


def fake_at_home(name: str, client_port: int, streamer: int, extra_args=(), **kwargs) -> FakeDvrkProcess:
    """The fake arm `name` (PSMn or ECM) at its home pose, streaming from 127.0.0.1:`streamer` to the client
    on `client_port`; also a context manager (its `summary` is set on exit)."""
    home = kinematics.ECM_HOME if name.upper().startswith("ECM") else kinematics.PSM_HOME
    return FakeDvrkProcess(name, client_port, port=streamer, extra_args=["--initial", *home, *extra_args], **kwargs)


def start_fake(scenario: DvrkScenario, label: str, client_port: int, extra_args=(), **kwargs) -> FakeDvrkProcess:
    """The fake arm of `label`, at home unless told otherwise, streaming from the scenario's streamer port."""
    name = getattr(scenario.driver, label).name
    return fake_at_home(name, client_port, streamer_port(scenario, label), extra_args, **kwargs)


class AggressiveGoal(LeafSystem):
    """An aggressive PSM goal: a fast yaw sine plus a far insertion step, so the filter and the
    station caps must work."""

    def __init__(self):
        super().__init__()
        self.DeclareVectorOutputPort("q", 6, self._calc)

    def _calc(self, context, output):
        t = context.get_time()
        q = np.array(kinematics.PSM_HOME, dtype=float)
        q[0] += 0.3 * np.sin(2 * np.pi * 2.0 * t)
        q[2] = 0.2 if t > 0.2 else q[2]
        q[3] = 2.0 if t > 0.3 else 0.0
        output.SetFromVector(q)


def fix_unused_inputs(builder, station, skip=()):
    """Zero sources on every contract input of `station` (PSM2's too, when it has one) but those named in `skip`."""
    for name, size in (CONTRACT_INPUTS | (PSM2_INPUTS if station.has_psm2 else {})).items():
        if name not in skip:
            source = builder.AddSystem(ConstantVectorSource(np.zeros(size)))
            builder.Connect(source.get_output_port(), station.GetInputPort(name))
