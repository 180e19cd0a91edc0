"""Live retuning of the fault_injector node through its parameters (ros2 param set)."""
from __future__ import annotations

import pytest

pytestmark = [pytest.mark.ros]

from helpers import FaultInjectorProbe  # noqa: E402


@pytest.mark.graph
def test_faults_are_switched_and_retuned_live_and_bad_values_rejected(ros_domain_id):
    with FaultInjectorProbe(ros_domain_id) as probe:
        def measured_angle(sample_time_s, angle_rad=0.1):
            return probe.sample([sample_time_s, angle_rad, 0.0, 5.05e6, 5.05e6])[1]

        set_parameters = probe.set_parameters
        assert measured_angle(1.0) == 0.1                       # case 1: the fault starts at 4 s
        results = set_parameters(**{'sensor_fault.onset_s': -2.0})
        assert not results[0].successful and 'onset_s' in results[0].reason   # out of range: rejected
        assert measured_angle(2.0) == 0.1                       # ... and nothing changed
        results = set_parameters(**{'sensor_fault.onset_s': 1.5})
        assert results[0].successful
        assert measured_angle(3.0) > 0.1                        # the retuned fault is on at 3 s
        assert set_parameters(**{'sensor_fault.enabled': False})[0].successful
        assert measured_angle(3.5) == 0.1                       # switched off live
