"""One station configuration: a `DvrkScenario` loaded with Drake's yaml_load_typed. Every timing field and
every safety cap reaches the built systems (simulated and hardware), and the shipped rig file is the block
that `dvrk-sf real` configs embed."""

import dataclasses
import pathlib

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder

from diagrams.compose import add_ecm_joint_increment_control, add_psm_cartesian_control
from diagrams.real.config import load_real_config
from dvrk_drake.scenario import SafetyCaps, load_scenario
from dvrk_drake.station import make_station
from dvrk_drake.timing import ControlTiming
from tests.dvrk_drake.fake_rig import crtk_scenario

ROOT = pathlib.Path(__file__).resolve().parents[2]

# Every field away from its default (and the defaults differ from each value here).
TIMING = ControlTiming(
    control_period=0.05, ik_tick_offset=0.003, filter_tick_offset=0.007, sample_offset=0.4, measurement_timeout=0.2
)
CAPS = SafetyCaps(
    psm_joint_velocity_max=[0.5, 0.5, 0.05, 1.0, 1.0, 1.0],
    ecm_joint_velocity_max=[0.2, 0.2, 0.02, 0.4],
    cartesian_speed_max=0.05,
    psm_insertion_floor=0.07,
    ecm_insertion_floor=0.05,
    ik_max_joint_step=[0.1, 0.1, 0.01, 0.3, 0.3, 0.3],
)
SCENARIO_YAML = f"""
driver: !SimulatedDriver {{mode: kinematic}}
timing: {dataclasses.asdict(TIMING)}
safety: {dataclasses.asdict(CAPS)}
"""


def _controls(station):
    """The PSM and the ECM controls on `station`, as diagrams.compose builds them (one builder each)."""
    psm = add_psm_cartesian_control(_builder_with(station), station)
    ecm = add_ecm_joint_increment_control(_builder_with(station), station, step_bound=0.01)
    return psm, ecm


def _builder_with(station):
    builder = DiagramBuilder()
    builder.AddSystem(station)
    return builder


def _assert_timing_and_caps_reach_the_controls(psm, ecm):
    read_back = {
        "control_period": {
            psm.ik.config.control_period,
            psm.safety.config.control_period,
            ecm.safety.config.control_period,
        },
        "ik_tick_offset": {psm.ik.config.tick_offset, ecm.safety.config.tick_offset},
        "filter_tick_offset": {psm.safety.config.tick_offset},
        "measurement_timeout": {psm.safety.config.measurement_timeout, ecm.safety.config.measurement_timeout},
    }
    for name, values in read_back.items():
        assert values == {getattr(TIMING, name)}, (name, values)
    assert psm.ik.config.max_joint_step == CAPS.ik_max_joint_step
    for control, arm in ((psm, "psm"), (ecm, "ecm")):
        config = control.safety.config
        assert list(config.joint_velocity_max) == getattr(CAPS, f"{arm}_joint_velocity_max")
        assert config.cartesian_speed_max == CAPS.cartesian_speed_max
        assert config.insertion_min == getattr(CAPS, f"{arm}_insertion_floor")
        np.testing.assert_allclose(
            config.joint_step_max(), np.asarray(getattr(CAPS, f"{arm}_joint_velocity_max")) * TIMING.control_period
        )
    return set(read_back)


def test_every_timing_field_and_cap_reaches_the_simulated_station_and_its_controls():
    scenario = load_scenario(data=SCENARIO_YAML)
    assert scenario.timing == TIMING and scenario.safety == CAPS
    station = make_station(scenario)
    psm, ecm = _controls(station)
    checked = _assert_timing_and_caps_reach_the_controls(psm, ecm)
    sample = station.GetSubsystemByName("kinematic_arms").GetUniquePeriodicDiscreteUpdateAttribute()
    assert (sample.period_sec(), sample.offset_sec()) == pytest.approx(
        (TIMING.control_period, TIMING.sample_offset * TIMING.control_period)
    )
    checked.add("sample_offset")
    assert checked == {field.name for field in dataclasses.fields(ControlTiming)}, "a timing field is not read back"
    assert {field.name for field in dataclasses.fields(SafetyCaps)} == set(dataclasses.asdict(CAPS))


def test_every_timing_field_and_cap_reaches_the_hardware_station_and_its_controls():
    scenario = dataclasses.replace(crtk_scenario(ecm=True, connect_timeout=1.5), timing=TIMING, safety=CAPS)
    station = make_station(scenario)
    try:
        _assert_timing_and_caps_reach_the_controls(*_controls(station))
        for interface in station.interfaces.values():
            assert interface.measurement_timeout == TIMING.measurement_timeout
            assert interface.first_measurement_timeout == 1.5
            assert interface.GetUniquePeriodicDiscreteUpdateAttribute().period_sec() == scenario.driver.servo_period
    finally:
        station.close()


def test_a_task_config_keeps_its_timing_on_the_station():
    """A task built with a staleness limit other than the default runs with it (it used to be dropped)."""
    from diagrams.tasks import make_task
    from diagrams.tasks.psm_reach_around import PsmReachAroundConfig

    config = PsmReachAroundConfig(measurement_timeout=0.2, ik_tick_offset=0.0015, filter_tick_offset=0.0025)
    task = make_task("psm-reach-around", config)
    timing = task.station.scenario.timing
    assert (timing.measurement_timeout, timing.ik_tick_offset, timing.filter_tick_offset) == (0.2, 0.0015, 0.0025)
    assert task.safety.config.measurement_timeout == 0.2
    assert (task.ik.config.tick_offset, task.safety.config.tick_offset) == (0.0015, 0.0025)


def test_the_shipped_rig_is_the_block_dvrk_sf_real_embeds():
    rig = load_scenario(ROOT / "docs/rig.example.yaml")
    assert rig.hardware and rig.driver.psm.streamer_address == "127.0.0.1:48061"
    assert rig.safety == SafetyCaps(), "the shipped caps are today's defaults"
    assert load_real_config(ROOT / "docs/lab.example.yaml").scenario == rig


@pytest.mark.parametrize(
    "text, field",
    [
        ("safety: {psm_insertion_floor: 0.01}", "safety.psm_insertion_floor"),
        ("safety: {cartesian_speed_max: .nan}", "safety.cartesian_speed_max"),
        ("safety: {ecm_joint_velocity_max: [1, 1]}", "safety.ecm_joint_velocity_max"),
        ("safety: {ik_max_joint_step: [0.1, 0.1, 0.01, 0.3, 0.3, -1]}", "safety.ik_max_joint_step"),
    ],
)
def test_a_bad_safety_cap_is_refused_naming_the_field(text, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        load_scenario(data=text)


def test_a_real_config_given_as_a_scenario_says_where_its_scenario_is():
    with pytest.raises(ValueError, match=r"unknown field 'scenario'.*load_real_config\(path\)\.scenario.*rig\.example"):
        load_scenario(ROOT / "docs/lab.example.yaml")
