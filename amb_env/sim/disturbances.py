"""Disturbance inputs of the closed loop: unbalance, hydraulic force, sensor noise, runout.

:class:`DisturbanceGenerator` produces the six disturbance inputs of
:data:`amb_env.channels.INPUTS` for one run, ``f_imp_x, f_imp_y`` [N] (force at the
impeller) and ``n_sens_x1 .. n_sens_y2`` [m] (additive at the displacement sensors).
Every default is an estimate (reasoning in ``docs/physics_parameters.md``, section 11):

==========================  ====================================================  ===============
component                   model                                                 default
==========================  ====================================================  ===============
unbalance (1x)              ``F = m U_g Omega`` rotating (``x cos, y sin``) at    G2.5: ``U_g =
                            the impeller, ``m`` = total rotor mass, i.e.          2.5 mm/s``
                            ``e = U_g / Omega`` (ISO 21940-11 grade)          (~15 N, rig A)
hydraulic (broadband)       white noise through a 4th-order Butterworth low-pass  3 N RMS at the
                            (``hydraulic_band_hz``), scaled ``(n / n_n)^2 (1 +    nominal point
                            2 (Q / Q_n - 1)^2)`` (affinity law; grows away from
                            best-efficiency flow), independent in x and y
sensor noise                white, ``rig.sensor.noise_rms`` per channel           0.3 um RMS
runout                      ``rig.sensor.runout`` at 1x, half of it at 2x,        2 um at 1x
                            rotating per sensor plane (``x cos, y sin``), phases
                            fixed per run
==========================  ====================================================  ===============

With a loose shaft nut the impeller's shift on its fit adds a 1x force of its own phase
(:mod:`amb_env.sim.fit_shift`; the simulator and the environment add it to this
generator's output where the truth says ``loose_nut``).

Everything is deterministic from the seed. The random parts (hydraulic force, sensor
noise) are drawn sequentially from the run's own :class:`numpy.random.Generator` stream
and filtered with carried filter state, and the periodic parts are functions of the
absolute sample index, so ``generate(1000)`` equals ``generate(500)`` followed by
``generate(500, 500)`` bit for bit.

The periodic parts are evaluated as ``e^{j Omega t_k} = e^{j Omega t_a} e^{j Omega (t_k -
t_a)}`` with an anchor ``t_a`` every :data:`ANCHOR` samples (``cos``/``sin`` once per
anchor, a per-run table for the rotation within): a function of ``k`` alone, with
``cos``/``sin`` evaluated once per anchor instead of per sample; it agrees with direct
evaluation to the rounding of the phase argument (1.1e-13 relative over 20 000 samples).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from functools import cache, lru_cache

import numba
import numpy as np
import scipy.signal

from amb_env.model.rigs import REFERENCE_TEMPERATURE_C, OperatingPoint, RigParams
from amb_env.model.water import water_ratios
from amb_env.sim._pcg64 import fill_standard_normal, get_state, set_state, standard_normal

__all__ = ["DisturbanceConfig", "DisturbanceGenerator", "generate_batch", "hydraulic_rms",
           "unbalance_force"]

N_DISTURBANCES = 6  # f_imp_x, f_imp_y, n_sens_x1, n_sens_y1, n_sens_x2, n_sens_y2
ANCHOR = 500  # samples between exact evaluations of the rotating phasor


@dataclass(frozen=True, repr=False)
class DisturbanceConfig:
    """Which disturbances act, and how strong (defaults: ``docs/physics_parameters.md``, section 11).

    Parameters
    ----------
    unbalance, hydraulic, sensor_noise, runout : bool
        Switch each component on or off (off gives exactly zero).
    balance_grade_mm_s : float
        Balance grade ``U_g = e Omega`` [mm/s] (ISO 1940-1 / ISO 21940-11; their guidance
        for pumps is G6.3, the default G2.5 is the next finer grade).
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
    """

    unbalance: bool = True
    hydraulic: bool = True
    sensor_noise: bool = True
    runout: bool = True
    balance_grade_mm_s: float = 2.5
    hydraulic_rms_n: float = 3.0
    hydraulic_band_hz: float = 500.0
    noise_rms_m: float | None = None
    runout_m: float | None = None
    runout_2x_ratio: float = 0.5
    unbalance_phase_rad: float | None = None
    runout_phase_rad: tuple[float, float, float, float] | None = None

    def __repr__(self) -> str:
        # the phase fields appear only when set, so cache keys of configs without them are unchanged
        items = [(f.name, getattr(self, f.name)) for f in fields(self)]
        items = [(k, v) for k, v in items if not (k in _OPTIONAL_FIELDS and v is None)]
        return f"DisturbanceConfig({', '.join(f'{k}={v!r}' for k, v in items)})"

    def __post_init__(self) -> None:
        for name in ("balance_grade_mm_s", "hydraulic_rms_n", "runout_2x_ratio",
                     "noise_rms_m", "runout_m"):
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

    @classmethod
    def none(cls) -> DisturbanceConfig:
        """All disturbances switched off."""
        return cls(unbalance=False, hydraulic=False, sensor_noise=False, runout=False)


_OPTIONAL_FIELDS = ("unbalance_phase_rad", "runout_phase_rad")
_MASS: dict[int, tuple[RigParams, float]] = {}


def rotor_mass(params: RigParams) -> float:
    """Total rotor mass: shaft elements plus rigid disks [kg] (remembered per params object;
    hashing the nested frozen parameters would cost more than the sum)."""
    hit = _MASS.get(id(params))
    if hit is None or hit[0] is not params:
        hit = _MASS[id(params)] = (params, float(sum(e.mass for e in params.elements)
                                                 + sum(d.mass for d in params.disks)))
    return hit[1]


def unbalance_force(params: RigParams, speed_rpm: float, grade_mm_s: float = 2.5) -> float:
    """Amplitude of the 1x unbalance force ``m e Omega^2 = m U_g Omega`` [N]."""
    omega = 2 * np.pi * speed_rpm / 60.0
    return rotor_mass(params) * grade_mm_s * 1e-3 * omega


def hydraulic_rms(params: RigParams, op: OperatingPoint, rms_nominal_n: float) -> float:
    """Hydraulic force RMS per direction at an operating point [N].

    ``F_rms = F_n (rho / rho_ref) (n / n_n)^2 (1 + 2 (Q / Q_n - 1)^2)``: the affinity law
    (force ~ rho n^2 D^4) and a rise away from best-efficiency flow (recirculation at
    part load, impeller-volute interaction at over-load; an estimate, +200 % at 0 and
    2 Q_n); the density ratio of :mod:`amb_env.model.water` only away from the reference
    water temperature.
    """
    nr = op.speed_rpm / params.nominal.speed_rpm
    qr = op.flow_m3h / params.nominal.flow_m3h
    rms = rms_nominal_n * nr**2 * (1.0 + 2.0 * (qr - 1.0) ** 2)
    if op.temperature_c != REFERENCE_TEMPERATURE_C:
        rms *= water_ratios(op.temperature_c, REFERENCE_TEMPERATURE_C)[0]
    return rms


@lru_cache(maxsize=64)
def _rotation(omega_dt: float) -> np.ndarray:
    """``e^{j omega_dt n}`` for ``n = 0 .. ANCHOR - 1`` (read-only, shared by the runs of one speed)."""
    rot = np.exp(1j * omega_dt * np.arange(ANCHOR))
    rot.flags.writeable = False
    return rot


@cache
def _lowpass(band_hz: float, fs: float) -> tuple[np.ndarray, float]:
    """Butterworth SOS and the RMS of its response to unit white noise."""
    if not band_hz < fs / 2:
        raise ValueError(f"DisturbanceConfig.hydraulic_band_hz = {band_hz!r}: must be below fs/2")
    sos = scipy.signal.butter(4, band_hz, fs=fs, output="sos")
    impulse = np.zeros(int(50 * fs / band_hz) + 1000)
    impulse[0] = 1.0
    return sos, float(np.sqrt(np.sum(scipy.signal.sosfilt(sos, impulse) ** 2)))


@numba.njit(cache=True, nogil=True)
def _sosfilt_batch(sos: np.ndarray, x: np.ndarray, zi: np.ndarray) -> None:
    """Filter ``x`` (runs, n, c) in place along axis 1 through the SOS cascade.

    State ``zi`` (runs, sections, c, 2) is carried; transposed direct form II per section,
    the same recursion as :func:`scipy.signal.sosfilt`.
    """
    for r in range(x.shape[0]):
        for k in range(x.shape[1]):
            for c in range(x.shape[2]):
                v = x[r, k, c]
                for s in range(sos.shape[0]):
                    y = sos[s, 0] * v + zi[r, s, c, 0]
                    zi[r, s, c, 0] = sos[s, 1] * v - sos[s, 4] * y + zi[r, s, c, 1]
                    zi[r, s, c, 1] = sos[s, 2] * v - sos[s, 5] * y
                    v = y
                x[r, k, c] = v


@numba.njit(cache=True, nogil=True)
def _generate_run(state: np.ndarray, out: np.ndarray, sos: np.ndarray, zi: np.ndarray,
                  gain: np.ndarray, start: int, omega_dt: float, rot: np.ndarray,
                  coef: np.ndarray) -> None:
    """One run's disturbances for samples ``start ..``, into ``out`` (n, 6): :func:`run_into`
    with the rotation table ``rot`` (complex)."""
    run_into(state, out, sos, zi, gain, start, omega_dt, rot.real.copy(), rot.imag.copy(), coef)


@numba.njit(inline="always")
def run_into(state: np.ndarray, out: np.ndarray, sos: np.ndarray, zi: np.ndarray, gain: np.ndarray,
             start: int, omega_dt: float, rc: np.ndarray, rs: np.ndarray, coef: np.ndarray) -> None:
    """One run's disturbances for samples ``start ..``, into ``out`` (n, 6), in one pass
    (the body of the numba kernels, inlined into each).

    Per sample: six standard normals from the PCG64 ``state`` (uint64[4], advanced in
    place; :mod:`amb_env.sim._pcg64`: the values of ``rng.standard_normal((n, 6))``), the first two
    through the SOS low-pass (state ``zi`` (sections, 2, 2) carried, transposed direct
    form II as :func:`scipy.signal.sosfilt`), times ``gain``, plus the 1x and 2x terms
    ``coef`` (4, 6) @ (cos, sin of 1x, 2x). ``e^{j phi_k}``, ``phi_k = omega_dt k``, is
    ``e^{j phi_a} (rc + j rs)[k - a]`` with the anchor ``a = k - k % ANCHOR``, so every
    value depends on the absolute index alone.
    """
    n_anchor = rc.shape[0]
    j = start % n_anchor
    phi = omega_dt * (start - j)
    ac, as_ = np.cos(phi), np.sin(phi)
    hi, lo, inc_hi, inc_lo = state[0], state[1], state[2], state[3]
    for k in range(out.shape[0]):
        for ch in range(N_DISTURBANCES):
            hi, lo, out[k, ch] = standard_normal(hi, lo, inc_hi, inc_lo)
        for ch in range(2):
            v = out[k, ch]
            for sec in range(sos.shape[0]):
                y = sos[sec, 0] * v + zi[sec, ch, 0]
                zi[sec, ch, 0] = sos[sec, 1] * v - sos[sec, 4] * y + zi[sec, ch, 1]
                zi[sec, ch, 1] = sos[sec, 2] * v - sos[sec, 5] * y
                v = y
            out[k, ch] = v
        if j == n_anchor:
            j = 0
            phi = omega_dt * (start + k)
            ac, as_ = np.cos(phi), np.sin(phi)
        c = ac * rc[j] - as_ * rs[j]
        s = as_ * rc[j] + ac * rs[j]
        c2 = c * c - s * s
        s2 = 2.0 * c * s
        for ch in range(N_DISTURBANCES):
            out[k, ch] = out[k, ch] * gain[ch] + (coef[0, ch] * c + coef[1, ch] * s + coef[2, ch] * c2
                                                  + coef[3, ch] * s2)
        j += 1
    state[0], state[1] = hi, lo


class DisturbanceGenerator:
    """The six disturbance inputs of one run, block after block.

    Parameters
    ----------
    params : RigParams
        Rig (rotor mass, sensor noise and runout, nominal point).
    op : OperatingPoint
        Speed [rpm] and flow [m^3/h], constant over the run.
    config : DisturbanceConfig
        Components and strengths.
    seed : int or numpy.random.SeedSequence
        Seed of the run; phases and the noise stream derive from it.
    fs : float
        Sample rate [Hz].
    """

    def __init__(self, params: RigParams, op: OperatingPoint, config: DisturbanceConfig,
                 seed: int | np.random.SeedSequence, fs: float = 1e4) -> None:
        self.params, self.op, self.config, self.fs = params, op, config, float(fs)
        self._seq = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        phase_seq, self._noise_seq = self._seq.spawn(2)  # children fixed once: rewind reuses them
        phases = np.random.default_rng(phase_seq).uniform(0, 2 * np.pi, 5)
        if config.unbalance_phase_rad is not None:
            phases[0] = config.unbalance_phase_rad
        if config.runout_phase_rad is not None:
            phases[1:] = config.runout_phase_rad
        self.omega = 2 * np.pi * op.speed_rpm / 60.0
        self.f_unbalance = unbalance_force(params, op.speed_rpm, config.balance_grade_mm_s)
        self.f_hydraulic_rms = hydraulic_rms(params, op, config.hydraulic_rms_n)
        s = params.sensor
        self.noise_rms = s.noise_rms if config.noise_rms_m is None else config.noise_rms_m
        self.runout = s.runout if config.runout_m is None else config.runout_m
        self.sos, sos_gain = _lowpass(config.hydraulic_band_hz, self.fs)
        # complex amplitudes x + j y of the 1x and 2x terms: impeller force, plane 1, plane 2
        self.coef1, self.coef2 = np.zeros(3, complex), np.zeros(3, complex)
        if config.unbalance:
            self.coef1[0] = self.f_unbalance * np.exp(1j * phases[0])
        if config.runout:
            self.coef1[1:] = self.runout * np.exp(1j * phases[1:3])
            self.coef2[1:] = self.runout * config.runout_2x_ratio * np.exp(1j * phases[3:5])
        # gains of the white streams; 0 when off (streams are drawn anyway, so switching
        # one component off leaves the others bit-identical)
        self.gain = np.zeros(N_DISTURBANCES)
        self.gain[:2] = self.f_hydraulic_rms / sos_gain if config.hydraulic else 0.0
        self.gain[2:] = self.noise_rms if config.sensor_noise else 0.0
        # real form: channel pair (x, y) of term a e^{j w t} is (Re, Im) = a cos - ... ;
        # rows (cos 1x, sin 1x, cos 2x, sin 2x), columns the 6 disturbance inputs
        P = np.zeros((4, N_DISTURBANCES))
        for h, coef in ((0, self.coef1), (1, self.coef2)):
            P[2 * h, 0::2], P[2 * h + 1, 0::2] = coef.real, -coef.imag
            P[2 * h, 1::2], P[2 * h + 1, 1::2] = coef.imag, coef.real
        self.periodic_coefficients = P
        self.rotation = _rotation(self.omega / self.fs)  # e^{j Omega n dt}, n < ANCHOR
        self.rewind()

    @property
    def rng(self) -> np.random.Generator:
        """A generator at the noise stream's current position (a new object; drawing from
        it does not advance this generator's stream)."""
        rng = np.random.default_rng(self._noise_seq)
        set_state(rng, self._pcg)
        return rng

    @property
    def pcg_state(self) -> np.ndarray:
        """PCG64 state of the noise stream at the current position, uint64[4] (a copy;
        :mod:`amb_env.sim._pcg64`)."""
        return self._pcg.copy()

    def rewind(self) -> None:
        """Go back to sample 0 (fresh noise stream and filter state)."""
        self._pcg = get_state(np.random.default_rng(self._noise_seq))  # PCG64, uint64[4]
        self.zi = np.zeros((1, self.sos.shape[0], 2, 2))
        self.position = 0

    def generate(self, n_samples: int, start_sample: int | None = None) -> np.ndarray:
        """Disturbances for samples ``start_sample .. start_sample + n_samples - 1``.

        Parameters
        ----------
        n_samples : int
            Number of samples.
        start_sample : int, optional
            Absolute index of the first sample; default: continue where the last call
            stopped. Jumping ahead draws and discards, going back rewinds.

        Returns
        -------
        ndarray, shape (n_samples, 6), float64
            ``f_imp_x, f_imp_y`` [N] and ``n_sens_x1, n_sens_y1, n_sens_x2, n_sens_y2`` [m].
        """
        return generate_batch([self], n_samples, start_sample)[0]

    def generate_into(self, out: np.ndarray, start_sample: int | None = None) -> np.ndarray:
        """:meth:`generate` into ``out`` (n_samples, 6) float64, any strides (e.g. the
        disturbance columns of a simulator input block); returns ``out``."""
        start = self.position if start_sample is None else int(start_sample)
        self.seek(start)
        _generate_run(self._pcg, out, self.sos, self.zi[0], self.gain, start, self.omega / self.fs,
                      self.rotation, self.periodic_coefficients)
        self.position += out.shape[0]
        return out

    def seek(self, start_sample: int) -> None:
        """Move the random stream to ``start_sample`` (rewind, or draw and discard)."""
        if start_sample < self.position:
            self.rewind()
        while self.position < start_sample:  # skip ahead in bounded chunks
            self.white(min(start_sample - self.position, 100_000))

    def white(self, n: int) -> np.ndarray:
        """Next ``n`` samples of the random parts, scaled, shape (n, 6)."""
        w = np.empty((1, n, N_DISTURBANCES))
        fill_standard_normal(self._pcg, w)
        _sosfilt_batch(self.sos, w[:, :, :2], self.zi)
        self.position += n
        return w[0] * self.gain


def generate_batch(gens: list[DisturbanceGenerator], n_samples: int,
                   start_sample: int | None = None, out: np.ndarray | None = None) -> np.ndarray:
    """Disturbances of several runs at once, shape (runs, n_samples, 6).

    Run ``r`` equals ``gens[r].generate(n_samples, start_sample)``: each run is one pass of
    a numba kernel over its own stream (draws, hydraulic low-pass, gains, periodic parts).
    ``out`` (float64 of that shape, any strides) is filled and returned instead of a new
    array.
    """
    runs = len(gens)
    starts = {g.position if start_sample is None else int(start_sample) for g in gens}
    if len(starts) != 1:
        raise ValueError("generate_batch: need >= 1 generator, all at the same sample")
    start = starts.pop()
    shape = (runs, n_samples, N_DISTURBANCES)
    if out is None:
        out = np.empty(shape)
    elif out.shape != shape or out.dtype != np.float64:
        raise ValueError(f"generate_batch: out must be float64 of shape {shape}")
    for r, g in enumerate(gens):
        g.generate_into(out[r], start)
    return out

