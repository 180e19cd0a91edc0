"""What a controller and an FDI are to the rig: the two interfaces every one of them implements.

Ours (model.controllers, model.observer.Nuio) and a user's plugin (model.plugins) alike run in
the in-process runner, in the controller and FDI nodes and in the sweep through these two
protocols only.  Every control period k (t_k = k T) the rig calls, in this order:

    fdi_output = fdi.update(sample)                      # Fdi
    u = controller.compute(sample, fdi_output, reference)  # Controller, through SafeController

``sample`` is the measured ``SensorSample`` (time [s], angle [rad] with the sensor fault,
velocity [rad/s], both chamber pressures [Pa]; a NaN/inf channel is a failed read-out),
``fdi_output`` the FDI's ``FdiOutput`` of the same sample, and ``reference`` the tuple
(q_d, dq_d, d2q_d, d3q_d) [rad, rad/s, rad/s^2, rad/s^3] at t_k.  ``compute`` returns the valve
command u [V] (a float; the plant saturates it) and then updates the controller's own states
over the control period T it was built with.

Optional capabilities have defaults on ``ControllerBase`` / ``FdiBase``; a class that does not
subclass them must define every member of the protocol (model.plugins checks this on loading).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple, Protocol, runtime_checkable

from .isolation import HEALTHY

if TYPE_CHECKING:   # model.observer implements Fdi on top of this module
    from .observer import FdiOutput
    from .plant import SensorSample

#: (q_d, dq_d, d2q_d, d3q_d) of the reference at t_k [rad, rad/s, rad/s^2, rad/s^3].
Reference = tuple


@runtime_checkable
class Controller(Protocol):
    """A position controller of the vane.  Defaults of the optional members: ``ControllerBase``."""

    #: The inputs it reads.  SafeController holds the last good command (then 0 V) on a sample where
    #: a channel it reads is NaN/inf and does not call ``compute`` then; channels it does not read may
    #: be NaN.  The pressures and the reference are always read.
    reads_angle_channel: bool        # the measured angle and the FDI's selected angle
    reads_velocity_channel: bool     # the measured velocity
    reads_fdi_estimate: bool         # the FDI's estimated angle x_hat_1
    #: Its parameters dataclass (built from the ``plugin`` section of controller.yaml), or None for a dict.
    Parameters: type | None
    #: True: one instance runs all lanes of a sweep, on arrays (model.plugins).
    accepts_arrays: bool

    def compute(self, sample: SensorSample, fdi: FdiOutput, reference: Reference) -> float:
        """The valve command u [V] of this sample; then the controller's states advance by T."""

    def missed_sample(self, applied_command_V: float) -> None:
        """A period without ``compute`` (an input it reads was invalid), with this command applied [V]."""

    def applied(self, applied_command_V: float, input_valid: bool) -> None:
        """The command applied over the coming period [V] (after the computation delay), every period."""

    def isolation(self) -> tuple[int, float]:
        """(sensor isolation code of model.isolation, its onset estimate [s] or NaN) of the last sample."""

    def estimates(self) -> tuple[float, float]:
        """Internal signals recorded with every sample: (d_hat [rad/s^2], f_a_hat [rad/s^3])."""


class ControllerBase:
    """The defaults of ``Controller``'s optional members: reads every channel, keeps no account of
    missed or applied commands, isolates nothing, records (d_hat, f_a_hat) = its
    ``last_disturbance_estimate`` and ``leakage_estimate`` (0 unless it sets them)."""

    reads_angle_channel = True
    reads_velocity_channel = True
    reads_fdi_estimate = True
    Parameters = None
    accepts_arrays = False
    last_disturbance_estimate = 0.0
    leakage_estimate = 0.0

    def missed_sample(self, applied_command_V: float) -> None:
        return None

    def applied(self, applied_command_V: float, input_valid: bool) -> None:
        return None

    def isolation(self) -> tuple[int, float]:
        return HEALTHY, math.nan

    def estimates(self) -> tuple[float, float]:
        return self.last_disturbance_estimate, self.leakage_estimate


@runtime_checkable
class Fdi(Protocol):
    """A fault detector and angle estimator.  Defaults of the optional members: ``FdiBase``."""

    #: Rising edges of its fault flag so far (reported at the end of a run).
    flag_rises: int
    #: Its parameters dataclass (built from the ``plugin`` section of fdi.yaml), or None for a dict.
    Parameters: type | None
    #: True: one instance runs all lanes of a sweep, on arrays (model.plugins).
    accepts_arrays: bool

    def update(self, sample: SensorSample) -> FdiOutput:
        """Its output for this sample: (time [s], estimated angle x_hat_1 [rad], fault estimate f_s_hat
        [rad], fault flag, the angle a controller should use [rad], whether the sample was valid)."""

    def reset_flag(self) -> None:
        """Clear the fault flag (a maintenance action)."""


class FdiBase:
    """The defaults of ``Fdi``'s optional members: counts no flag rises, nothing to reset."""

    flag_rises = 0
    Parameters = None
    accepts_arrays = False

    def reset_flag(self) -> None:
        return None


class Members(NamedTuple):
    """The members a protocol requires (for a one-line error naming the missing ones)."""
    methods: tuple
    attributes: tuple


CONTROLLER_MEMBERS = Members(('compute', 'missed_sample', 'applied', 'isolation', 'estimates'),
                             ('reads_angle_channel', 'reads_velocity_channel', 'reads_fdi_estimate',
                              'Parameters', 'accepts_arrays'))
FDI_MEMBERS = Members(('update', 'reset_flag'), ('flag_rises', 'Parameters', 'accepts_arrays'))
