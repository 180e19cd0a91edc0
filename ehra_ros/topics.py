"""Topic names, message layouts and QoS intent of the node graph (no ROS import).

Vector signals on the step path are std_msgs/Float64MultiArray with one labelled
dimension whose label lists the fields in order (units in the names); the first field is
always the sample time [s] of the step they belong to, so a step's messages can be
matched and checked without a header.  Scalars are std_msgs/Float64 or Bool.
"""
from __future__ import annotations

import struct

NAMESPACE = '/ehra'
CLOCK = '/clock'
DIAGNOSTICS = '/diagnostics'

RAW_SENSORS = f'{NAMESPACE}/sensors/raw'              # plant -> fault_injector
MEASURED_SENSORS = f'{NAMESPACE}/sensors/measured'    # fault_injector -> fdi, controller
ACTUATOR_FAULTS = f'{NAMESPACE}/faults/actuator'      # fault_injector -> plant
FAULT_FLAG = f'{NAMESPACE}/fdi/fault_flag'            # fdi -> controller (std_msgs/Bool)
ESTIMATED_ANGLE = f'{NAMESPACE}/fdi/estimated_angle'  # fdi -> controller (std_msgs/Float64, rad)
FAULT_ESTIMATE = f'{NAMESPACE}/fdi/fault_estimate'    # fdi -> (record) (std_msgs/Float64, rad)
VALVE_COMMAND = f'{NAMESPACE}/valve_command'          # controller -> plant (std_msgs/Float64, V)
CONTROLLER_STATE = f'{NAMESPACE}/controller/state'    # controller -> (record)
TRUTH_STATE = f'{NAMESPACE}/truth/state'              # plant -> (record/analysis only)
TRUTH_FAULTS = f'{NAMESPACE}/truth/faults'            # fault_injector -> (record/analysis only)
RUN_INFO = f'{NAMESPACE}/run_info'                    # every node, latched std_msgs/String JSON

SENSOR_FIELDS = ('sample_time_s', 'angle_rad', 'velocity_rad_s', 'chamber_1_pressure_Pa', 'chamber_2_pressure_Pa')
ACTUATOR_FAULT_FIELDS = ('sample_time_s', 'leakage_coefficient_m4_sqrtN_s', 'disturbance_viscous_gain_per_s',
                         'disturbance_coulomb_rad_s2')
TRUTH_STATE_FIELDS = ('sample_time_s', 'angle_rad', 'velocity_rad_s', 'chamber_1_pressure_Pa',
                      'chamber_2_pressure_Pa', 'reference_rad')
TRUTH_FAULT_FIELDS = ('sample_time_s', 'sensor_fault_rad', 'leakage_coefficient_m4_sqrtN_s', 'disturbance_rad_s2')
CONTROLLER_STATE_FIELDS = ('sample_time_s', 'selected_angle_rad', 'reference_rad', 'disturbance_estimate_rad_s2',
                           'leakage_estimate_rad_s3', 'sensor_fault_flagged', 'input_valid')

LAYOUTS = {RAW_SENSORS: SENSOR_FIELDS, MEASURED_SENSORS: SENSOR_FIELDS, ACTUATOR_FAULTS: ACTUATOR_FAULT_FIELDS,
           TRUTH_STATE: TRUTH_STATE_FIELDS, TRUTH_FAULTS: TRUTH_FAULT_FIELDS,
           CONTROLLER_STATE: CONTROLLER_STATE_FIELDS}

# Topics that carry exactly one message per control step.
STEP_TOPICS = (RAW_SENSORS, MEASURED_SENSORS, ACTUATOR_FAULTS, FAULT_FLAG, ESTIMATED_ANGLE, FAULT_ESTIMATE,
               VALVE_COMMAND, CONTROLLER_STATE, TRUTH_STATE, TRUTH_FAULTS)


def trailing_doubles(raw: bytes, size: int) -> tuple | None:
    """The ``size`` doubles of a serialized Float64MultiArray, read without deserializing.

    The data sequence is the message's last field: in little-endian CDR its doubles are
    the final 8 * size bytes, preceded by the uint32 sequence length, directly or after 4
    bytes of alignment padding.  Returns None when the message is not in that form
    (big-endian, another length), so the caller deserializes it in full.
    """
    end = len(raw) - 8 * size
    if len(raw) < 4 or raw[1] != 1 or end < 12:
        return None
    if int.from_bytes(raw[end - 4:end], 'little') != size and int.from_bytes(raw[end - 8:end - 4], 'little') != size:
        return None
    return struct.unpack_from(f'<{size}d', raw, end)
