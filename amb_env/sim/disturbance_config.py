"""Which disturbances act on a run, and how strong: :class:`DisturbanceConfig`.

Every default is an estimate (reasoning in ``docs/physics_parameters.md``, section 11, and
in :mod:`amb_env.sim.disturbances` / :mod:`amb_env.sim.tones`). Every component can be
switched off alone; the random streams are drawn either way, so switching one off leaves
the others bit-identical.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

__all__ = ["MAINS_CURRENT_A", "MAINS_SENSOR_M", "DisturbanceConfig"]

#: Mains pickup at the displacement sensors, amplitude of each harmonic 1..6 of the mains
#: frequency [m] (an estimate: 0.1 um at 50 Hz, a third of the sensor noise RMS; the odd
#: harmonics of rectifier loads stronger than the even ones).
MAINS_SENSOR_M: tuple[float, ...] = (0.10e-6, 0.03e-6, 0.05e-6, 0.02e-6, 0.03e-6, 0.02e-6)
#: Mains pickup on the coil-current measurement, per harmonic 1..6 [A] (an estimate:
#: 5 mA at 50 Hz, 0.15 % of the bias current).
MAINS_CURRENT_A: tuple[float, ...] = (5e-3, 1.5e-3, 3e-3, 1e-3, 2e-3, 1e-3)


@dataclass(frozen=True, repr=False)
class DisturbanceConfig:
    """Which disturbances act, and how strong (defaults: ``docs/physics_parameters.md``, section 11).

    Parameters
    ----------
    unbalance, hydraulic, sensor_noise, runout : bool
        Switch each component on or off (off gives exactly zero).
    blade_pass, mains : bool
        Switch the tonal lines on or off: the blade-pass force at ``z n`` at the impeller,
        the mains pickup at the sensors and on the current measurement.
    balance_grade_mm_s : float
        Balance grade ``U_g = e Omega`` [mm/s]. Default G6.3, the grade ISO 1940-1 /
        ISO 21940-11 (table of rotor types) give for pump impellers; API 610's finer limit
        (G2.5 or ``4 W / n``) is for heavy-duty petroleum pumps, which the rigs are not.
    hydraulic_rms_n : float
        RMS of the broadband hydraulic force per direction at the nominal point [N].
    hydraulic_band_hz : float
        Corner frequency of the hydraulic force's low-pass [Hz].
    noise_rms_m, runout_m : float or None
        Sensor noise RMS and 1x runout amplitude [m]; ``None`` takes ``rig.sensor``.
    runout_2x_ratio : float
        2x runout amplitude relative to 1x [-].
    unbalance_phase_rad : float or None
        Fixed unbalance phase [rad] (a fleet unit's); ``None``: drawn per run from the seed.
    runout_phase_rad : tuple of 4 float or None
        Fixed runout phases [rad], plane 1 and 2 at 1x, then at 2x; ``None``: per run.
        (The per-run phases are drawn either way, so the noise streams do not change.)
    blade_pass_n : float
        Amplitude of the rotating blade-pass force at the nominal point [N]
        (:func:`amb_env.sim.tones.blade_pass_amplitude`).
    mains_hz : float
        Mains frequency [Hz] (50 Hz grid; 60 Hz where it applies).
    mains_sensor_m, mains_current_a : tuple of float
        Amplitude of each mains harmonic 1, 2, ... at every displacement sensor [m] and
        on every current channel [A] (:data:`MAINS_SENSOR_M`, :data:`MAINS_CURRENT_A`).
    """

    unbalance: bool = True
    hydraulic: bool = True
    sensor_noise: bool = True
    runout: bool = True
    balance_grade_mm_s: float = 6.3
    hydraulic_rms_n: float = 3.0
    hydraulic_band_hz: float = 500.0
    noise_rms_m: float | None = None
    runout_m: float | None = None
    runout_2x_ratio: float = 0.5
    unbalance_phase_rad: float | None = None
    runout_phase_rad: tuple[float, float, float, float] | None = None
    blade_pass: bool = True
    mains: bool = True
    blade_pass_n: float = 2.0
    mains_hz: float = 50.0
    mains_sensor_m: tuple[float, ...] = MAINS_SENSOR_M
    mains_current_a: tuple[float, ...] = MAINS_CURRENT_A

    def __repr__(self) -> str:
        # the phase fields appear only when set, so cache keys of configs without them are unchanged
        items = [(f.name, getattr(self, f.name)) for f in fields(self)]
        items = [(k, v) for k, v in items if not (k in _OPTIONAL_FIELDS and v is None)]
        return f"DisturbanceConfig({', '.join(f'{k}={v!r}' for k, v in items)})"

    def __post_init__(self) -> None:
        for name in ("balance_grade_mm_s", "hydraulic_rms_n", "runout_2x_ratio",
                     "noise_rms_m", "runout_m", "blade_pass_n"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value >= 0):
                raise ValueError(f"DisturbanceConfig.{name} = {value!r}: must be finite and >= 0")
        if self.unbalance_phase_rad is not None and not np.isfinite(self.unbalance_phase_rad):
            raise ValueError(f"DisturbanceConfig.unbalance_phase_rad = {self.unbalance_phase_rad!r}: must be finite")
        if self.runout_phase_rad is not None and not (len(self.runout_phase_rad) == 4
                                                      and np.all(np.isfinite(self.runout_phase_rad))):
            raise ValueError(f"DisturbanceConfig.runout_phase_rad = {self.runout_phase_rad!r}: must be 4 finite "
                             "phases [rad] (plane 1, plane 2 at 1x, then at 2x)")
        if not (np.isfinite(self.hydraulic_band_hz) and self.hydraulic_band_hz > 0):
            raise ValueError(f"DisturbanceConfig.hydraulic_band_hz = {self.hydraulic_band_hz!r}: "
                             "must be > 0 and below fs / 2")
        if not (np.isfinite(self.mains_hz) and 0 < self.mains_hz <= 1000):
            raise ValueError(f"DisturbanceConfig.mains_hz = {self.mains_hz!r}: must be in (0, 1000] Hz "
                             "(50 or 60 Hz grids)")
        for name in ("mains_sensor_m", "mains_current_a"):
            amps = getattr(self, name)
            ok = isinstance(amps, tuple) and 1 <= len(amps) <= 20
            if not (ok and all(isinstance(a, int | float) and np.isfinite(a) and a >= 0 for a in amps)):
                raise ValueError(f"DisturbanceConfig.{name} = {amps!r}: must be a tuple of 1..20 finite "
                                 "amplitudes >= 0, one per mains harmonic")

    @classmethod
    def none(cls) -> DisturbanceConfig:
        """All disturbances switched off."""
        return cls(unbalance=False, hydraulic=False, sensor_noise=False, runout=False, blade_pass=False,
                   mains=False)

    def scaled(self, scale: float, sensor_noise_m: float, runout_m: float) -> DisturbanceConfig:
        """Every component's strength times ``scale`` (off at 0): the environment's ``noise_scale``.

        ``sensor_noise_m`` and ``runout_m`` are the rig's values the scale applies to [m].
        """
        on = scale > 0
        return DisturbanceConfig(
            unbalance=on, hydraulic=on, sensor_noise=on, runout=on, blade_pass=on, mains=on,
            hydraulic_rms_n=self.hydraulic_rms_n * scale, noise_rms_m=sensor_noise_m * scale,
            runout_m=runout_m * scale, blade_pass_n=self.blade_pass_n * scale,
            mains_sensor_m=tuple(a * scale for a in self.mains_sensor_m),
            mains_current_a=tuple(a * scale for a in self.mains_current_a),
        )


_OPTIONAL_FIELDS = ("unbalance_phase_rad", "runout_phase_rad")
