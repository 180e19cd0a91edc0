"""Contract-1 bags in a contract-2 graph (pure: no ROS import).

A bag recorded before contract 2 carries the measured sensors as one Float64MultiArray
per sample (ehra_ros.ros.contract_v1).  To replay it into today's nodes (``ehra replay-fdi``,
the player with ``upgrade_contract_v1``), :class:`ContractV1Upgrade` turns each such
message into the three contract-2 reading messages of the same sample (stamped with its
sample time); the JointState effort A (P1 - P2) takes A from the recorded plant's run
info and the pressure variances from the recorded scenario's sensor noise, as the fault
injector would have published them.  Every other message plays as recorded.
"""
from __future__ import annotations

from ..ros import cdr, contract, contract_v1, messages
from ..model.parameters import PlantParameters
from ..model.plant import SensorSample


class ContractV1Upgrade:
    """recorded (topic, raw) -> [(topic to publish, raw), ...]."""

    def __init__(self):
        self.displacement_m3_rad = PlantParameters().displacement_m3_rad
        self.variances_Pa2 = (0.0, 0.0)
        self.upgraded = 0

    def published_topics(self, recorded_topic: str) -> tuple[str, ...]:
        if recorded_topic == contract_v1.MEASURED_SENSORS:
            return contract.MEASURED_SENSOR_TOPICS
        return (recorded_topic,)

    def __call__(self, topic: str, raw: bytes) -> list[tuple[str, bytes]]:
        if topic == contract.RUN_INFO:
            self._learn(raw)
            return [(topic, raw)]
        if topic != contract_v1.MEASURED_SENSORS:
            return [(topic, raw)]
        _, values = cdr.decode_float64_array(raw)
        if len(values) != len(contract_v1.SENSOR_FIELDS):
            raise cdr.CdrError(f'{topic}: {len(values)} values, expected {len(contract_v1.SENSOR_FIELDS)}')
        self.upgraded += 1
        readings = messages.encode_readings(SensorSample(*values), self.displacement_m3_rad, self.variances_Pa2)
        return list(zip(contract.MEASURED_SENSOR_TOPICS, readings))

    def _learn(self, raw: bytes) -> None:
        try:
            info = contract.parse_run_info(cdr.decode_string(raw))
        except cdr.CdrError:
            return
        if info is None:
            return
        if info.get('node') == 'plant':
            self.displacement_m3_rad = float(info.get('plant', {}).get('displacement_m3_rad',
                                                                        self.displacement_m3_rad))
        noise = (info.get('scenario') or {}).get('sensor_noise') if info.get('node') == 'fault_injector' else None
        if noise:
            self.variances_Pa2 = ((float(noise['chamber_1_pressure_std_MPa']) * 1e6) ** 2,
                                  (float(noise['chamber_2_pressure_std_MPa']) * 1e6) ** 2)
