"""Parameter sets of the AMB system's components, as frozen dataclasses in SI units.

Each dataclass validates itself in ``__post_init__`` and derives its secondary
quantities (``ki``, ``ks``, seal coefficients ...) as properties, so a change made with
:func:`dataclasses.replace` can never leave a stale derived value behind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from amb_env.constants import FS_HZ

MU0 = 4e-7 * math.pi  # vacuum permeability [H/m]


def _check_positive(obj: object, *names: str, allow_zero: bool = False) -> None:
    cls = type(obj).__name__
    for name in names:
        value = getattr(obj, name)
        ok = math.isfinite(value) and (value >= 0 if allow_zero else value > 0)
        if not ok:
            rule = ">= 0" if allow_zero else "> 0"
            raise ValueError(f"{cls}.{name} = {value!r}: must be finite and {rule}")


@dataclass(frozen=True)
class BearingParams:
    """Radial magnetic bearing, one per plane, 8-pole stator, push-pull per axis (eq. 1-2).

    Parameters
    ----------
    g0 : float
        Nominal air gap [m].
    i0 : float
        Bias current [A].
    turns : int
        Turns per electromagnet (pole pair).
    pole_area : float
        Pole face area [m^2].
    pole_angle_deg : float
        Half angle between the two poles of one electromagnet [deg] (22.5 for 8 poles).
    eddy_corner_hz : float or None
        Corner frequency of the eddy-current force lag (``None``: no eddy currents).
    """

    g0: float = 0.5e-3
    i0: float = 3.5
    turns: int = 120
    pole_area: float = 9.77e-4
    pole_angle_deg: float = 22.5
    eddy_corner_hz: float | None = None

    def __post_init__(self) -> None:
        _check_positive(self, "g0", "i0", "turns", "pole_area")
        if self.eddy_corner_hz is not None:
            _check_positive(self, "eddy_corner_hz")

    @property
    def k_mag(self) -> float:
        """Magnet constant ``mu0 N^2 A cos(alpha) / 4`` [N m^2 / A^2]."""
        return MU0 * self.turns**2 * self.pole_area * math.cos(math.radians(self.pole_angle_deg)) / 4

    @property
    def ki(self) -> float:
        """Force-current factor ``4 k i0 / g0^2`` [N/A]."""
        return 4 * self.k_mag * self.i0 / self.g0**2

    @property
    def ks(self) -> float:
        """Negative (destabilising) force-displacement factor ``4 k i0^2 / g0^3`` [N/m]."""
        return 4 * self.k_mag * self.i0**2 / self.g0**3

    @property
    def peak_force(self) -> float:
        """Peak force of one axis at full control current ``i = i0``, centred rotor [N]."""
        return self.ki * self.i0


@dataclass(frozen=True)
class AmplifierParams:
    """First-order current amplifier ``i = k_SR / (1 + s T_SR) i_ref`` (eq. 1).

    ``bandwidth_hz = None`` makes the amplifier ideal (``i = k_SR i_ref``).
    """

    gain: float = 1.0  # k_SR [A/A]
    bandwidth_hz: float | None = 1500.0

    def __post_init__(self) -> None:
        _check_positive(self, "gain")
        if self.bandwidth_hz is not None:
            _check_positive(self, "bandwidth_hz")


@dataclass(frozen=True)
class ActuatorLimits:
    """Limits of one electromagnet's coil and its amplifier (the same on every axis).

    Each axis is a push-pull pair: the two coils carry ``i0 + i`` and ``i0 - i`` for a
    control current ``i``, and stay in range while both are in ``[0, i_max]``, i.e.
    ``|i| <= min(i0, i_max - i0)``. The amplifier drives each coil with at most
    ``u_max``: ``|R i_coil + L di_coil/dt| <= u_max`` (the motion-induced voltage, below
    1 V at the rigs' vibration levels, is neglected). Outside either range the force is no
    longer the linear ``ki i - ks x`` of the model.

    Parameters
    ----------
    i_max : float
        Largest coil current [A] (amplifier current limit).
    resistance : float
        Coil resistance [Ohm].
    inductance : float
        Coil inductance at the nominal gap [H].
    u_max : float
        Amplifier supply (largest coil voltage) [V].
    """

    i_max: float = 7.0
    resistance: float = 0.25
    inductance: float = 17.7e-3
    u_max: float = 150.0

    def __post_init__(self) -> None:
        _check_positive(self, "i_max", "resistance", "inductance", "u_max")

    def control_range(self, i0: float) -> float:
        """Largest control current ``min(i0, i_max - i0)`` [A] that keeps both coils in ``[0, i_max]``."""
        return min(i0, self.i_max - i0)


@dataclass(frozen=True)
class SensorParams:
    """Eddy-current displacement sensor, one per axis, in its own plane.

    ``collocated = True`` places the sensors in the bearing planes (an idealisation).
    """

    gain: float = 1.0  # calibrated output per displacement [m/m]
    bandwidth_hz: float = 5000.0
    noise_rms: float = 0.3e-6  # [m] over the full bandwidth
    runout: float = 2.0e-6  # [m] amplitude at 1x (and half of it at 2x)
    collocated: bool = False

    def __post_init__(self) -> None:
        _check_positive(self, "gain", "bandwidth_hz")
        _check_positive(self, "noise_rms", "runout", allow_zero=True)


@dataclass(frozen=True)
class HousingParams:
    """Substructure (bearing housing) mode of eq. (4)-(5), acting at one bearing plane.

    The housing moves along the unit vector at ``direction_deg`` (135 deg gives the
    paper's ``(-sin 45, cos 45)``). Bearing forces react on it, and the sensor, which is
    mounted on it, measures rotor displacement relative to it.
    """

    enabled: bool = True
    f0_hz: float = 180.0
    damping: float = 0.03  # D_LG [-]
    modal_mass: float = 15.0  # [kg]; c_sub = 1 / sqrt(modal_mass)
    direction_deg: float = 135.0
    plane: int = 1  # 1 or 2

    def __post_init__(self) -> None:
        _check_positive(self, "f0_hz", "damping", "modal_mass")
        if self.plane not in (1, 2):
            raise ValueError(f"HousingParams.plane = {self.plane!r}: must be 1 or 2")


@dataclass(frozen=True)
class PIDParams:
    """Digital PID with derivative filter and 2nd-order low-pass for one bearing plane (eq. 6).

    ``C(s) = kp (1 + 1 / (Ti s) + Td s / (1 + Td s / N)) / (1 + s / w_lp)^2``, discretised
    with Tustin at ``fs``.
    """

    kp: float  # [A/m]
    Ti: float  # [s]
    Td: float  # [s]
    N: float = 8.0
    f_lp_hz: float = 2500.0

    def __post_init__(self) -> None:
        _check_positive(self, "kp", "Ti", "Td", "N", "f_lp_hz")


@dataclass(frozen=True)
class ControllerParams:
    """Decentralised controller: one :class:`PIDParams` per bearing plane."""

    plane1: PIDParams
    plane2: PIDParams
    fs: float = FS_HZ  # [Hz]
    delay_samples: int = 1  # computation delay of the digital controller
    extra_delay_s: float = 0.0  # additional (possibly fractional) delay [s]

    def __post_init__(self) -> None:
        _check_positive(self, "fs")
        _check_positive(self, "delay_samples", "extra_delay_s", allow_zero=True)

    @property
    def dt(self) -> float:
        return 1.0 / self.fs
