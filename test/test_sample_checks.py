"""Samples against the contract (issue 14): layout, control-grid stamps, plausible values; no
controller output is ever non-finite; vane end stops in the plant, reported in the analysis;
the plant takes only inputs that answer the sample it published."""
from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from ehra_ros.ros import cdr, contract, messages
from ehra_ros.model.config import load_rig_config
from ehra_ros.model.controllers import CONTROLLER_TYPES, make_controller
from ehra_ros.model.observer import FdiOutput
from ehra_ros.model.parameters import DEG, PlantParameters
from ehra_ros.model.plant import EhraPlant, SensorSample

import synthetic_bags as known

ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------ the contract check
def _joint_state(names=(contract.VANE_JOINT,), position=(0.1,), velocity=(0.2,), effort=(3.0,), stamp=1_000_000):
    return cdr.encode_joint_state(stamp, contract.FRAME_ID, names, position, velocity, effort)


def test_a_reading_beyond_the_plausible_range_is_a_failed_read_out():
    stamp, value, implausible = messages.decode_reading_part('joint_state', _joint_state(position=(1e308,)))
    assert stamp == 1_000_000 and math.isnan(value[0]) and value[1] == 0.2 and implausible == 1
    _, value, implausible = messages.decode_reading_part('joint_state', _joint_state(position=(math.nan,)))
    assert math.isnan(value[0]) and implausible == 0   # a NaN read-out is a read-out failure already
    raw = cdr.encode_fluid_pressure(0, contract.FRAME_ID, 5e9, 0.0)
    _, pressure, implausible = messages.decode_reading_part('chamber_1_pressure', raw)
    assert math.isnan(pressure) and implausible == 1


@pytest.mark.parametrize('shape', [
    dict(names=('vane', 'vane_2'), position=(0.1, 0.2), velocity=(0.2, 0.3), effort=(3.0, 4.0)),  # two joints
    dict(names=('servo_valve',)),                       # another joint
    dict(velocity=()),                                  # a field missing
    dict(position=(0.1, 0.2)),                          # an extra value
])
def test_a_reading_whose_layout_is_not_the_contract_is_malformed(shape):
    with pytest.raises(cdr.CdrError, match='expected'):
        messages.decode_reading_part('joint_state', _joint_state(**shape))


def test_a_command_must_be_one_servo_valve_effort():
    assert messages.decode_command(messages.encode_command(0.5, 2.0)) == (500_000_000, 2.0)
    with pytest.raises(cdr.CdrError):
        messages.decode_command(cdr.encode_joint_state(0, contract.FRAME_ID, (contract.VALVE_JOINT,),
                                                       effort=(1.0, 2.0)))


def test_a_float64_array_with_another_label_or_size_is_malformed():
    codec = messages.LayoutCodec(contract.ACTUATOR_FAULTS)
    six = cdr.encode_float64_array(codec.label, [0.0] * 6)
    with pytest.raises(cdr.CdrError):
        codec.decode(six)
    with pytest.raises(cdr.CdrError):
        codec.decode(cdr.encode_float64_array('a,b,c,d', [0.0] * 4))


def test_stamps_off_the_control_grid_are_no_samples():
    period = 1e-3
    assert all(messages.on_control_grid(messages.stamp_ns(k * period), period) for k in (0, 1, 7, 999, 123456))
    assert not messages.on_control_grid(messages.stamp_ns(0.0015), period)
    assert not messages.on_control_grid(-1_000_000, period)


# ------------------------------------------------------------------ no non-finite command
@pytest.mark.parametrize('controller_type', CONTROLLER_TYPES)
def test_no_controller_output_is_ever_non_finite(controller_type):
    """Huge finite readings (1e308: the ABTSMC made NaN of it) and an overflowing reference."""
    config = load_rig_config(controller_type=controller_type)
    controller = make_controller(config.controller, config.control_period_s)
    commands = []
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)   # numpy says so when the inner one overflows
        for k in range(40):
            huge = k in (5, 6, 20)
            sample = SensorSample(k * 1e-3, 1e308 if huge else 0.01, -1e308 if k == 6 else 0.0,
                                  1e308 if k == 20 else 5.5e6, 4.5e6)
            fdi = FdiOutput(sample.time_s, sample.angle_rad, math.nan, False, sample.angle_rad, True)
            reference = (1e308, 1e308, 0.0, 0.0) if k == 30 else (0.0, 0.0, 0.0, 0.0)
            commands.append(controller.compute(sample, fdi, reference))
    assert all(math.isfinite(u) and abs(u) <= config.plant.valve_saturation_V for u in commands), commands
    assert controller.input_valid   # good samples after the huge ones: valid again


# ------------------------------------------------------------------ end stops
def test_a_runaway_hits_the_end_stop_and_stays_there():
    plant = EhraPlant(PlantParameters(), 1e-3)
    angles = []
    for _ in range(1000):   # 1 s at +10 V: without the stops the vane turned to ~300 deg
        plant.advance(10.0)
        angles.append(plant.state[0])
    stop = PlantParameters().end_stop_angle_rad
    assert stop == pytest.approx(45 * DEG) and stop > 30 * DEG   # beyond the paper's working range
    assert max(angles) == stop and angles[-1] == stop and plant.state[1] == 0.0
    assert plant.end_stop_contacts == 1 and plant.at_end_stop == 1
    for _ in range(1000):   # and back onto the other stop
        plant.advance(-10.0)
    assert plant.state[0] == -stop and plant.end_stop_contacts == 2 and plant.at_end_stop == -1


def test_the_vectorised_plant_has_the_same_end_stops():
    from ehra_ros.sim.sweep.vectorised import LanePlant

    period = 1e-3
    lanes = LanePlant(PlantParameters(), period, 3, slice(0, 0), slice(0, 0))
    scalar = [EhraPlant(PlantParameters(), period) for _ in range(3)]
    commands = np.array([10.0, -10.0, 0.5])
    for _ in range(400):
        lanes.advance(commands)
        for plant, u in zip(scalar, commands):
            plant.advance(float(u))
    for i, plant in enumerate(scalar):
        np.testing.assert_allclose(lanes.state[:, i], plant.state, rtol=1e-9, atol=1e-6)
    assert abs(lanes.state[0, 0]) == PlantParameters().end_stop_angle_rad


def test_the_analysis_reports_end_stop_contacts(tmp_path):
    from ehra_ros.offline.bag_analysis import read_bag, run_metrics

    stop_rad = 8 * DEG   # the known run's true angle (10 deg sine + 1 deg) crosses it twice a period
    bag = known.write_known_run(tmp_path / 'stops', 'pidc', plant=PlantParameters(end_stop_angle_rad=stop_rad))
    run = read_bag(bag)
    run_metrics(run)
    notes = [n for n in run.notes if 'end stop' in n]
    angle = np.array([known.known_signals(k)['angle'] for k in range(known.STEPS)])
    on = np.abs(angle) >= stop_rad
    contacts = int((on & ~np.concatenate(([False], on[:-1]))).sum())
    assert contacts >= 1
    assert len(notes) == 1 and f'{contacts} time(s)' in notes[0] and f'{int(on.sum())} step(s)' in notes[0], run.notes
    plain = read_bag(known.write_known_run(tmp_path / 'free', 'pidc'))
    run_metrics(plain)
    assert not any('end stop' in n for n in plain.notes)


# ------------------------------------------------------------------ the plant's lockstep inputs
@pytest.fixture
def lockstep_plant(ros_domain_id):
    """The plant node in this process (not stepping: its current sample is t = 0)."""
    import rclpy

    from ehra_ros.nodes.plant_node import Plant

    rclpy.init(args=['--ros-args', '-p', 'use_sim_time:=true', '-p', 'recording:=false', '-p', 'scenario:=case1'],
               domain_id=ros_domain_id)
    plant = Plant()
    yield plant
    plant.destroy_node()
    rclpy.try_shutdown()


@pytest.mark.ros
def test_the_plant_queues_no_input_for_a_later_sample(lockstep_plant):
    """Before: a well-formed command stamped with a later sample waited in the lockstep queue and
    was used when the plant got there (a foreign publisher's 10 V commands drove the vane)."""
    plant = lockstep_plant
    for k in range(1, 200):
        plant.on_command(messages.encode_command(k * 1e-3, 10.0))
    assert plant.inputs.pending == {}
    assert plant.unanswerable == {contract.VALVE_COMMAND: 199}
    plant.on_command(messages.encode_command(0.0, 2.5))   # the current sample's: kept
    assert plant.inputs.pending == {0: {'command': 2.5}}


@pytest.mark.ros
def test_a_bad_command_for_the_current_sample_is_0V(lockstep_plant):
    plant = lockstep_plant
    plant.on_command(messages.encode_command(0.0, math.nan))
    assert plant.inputs.pending == {0: {'command': 0.0}}
    assert plant.io.implausible == {contract.VALVE_COMMAND: 1}
