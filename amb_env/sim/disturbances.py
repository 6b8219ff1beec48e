"""Disturbance inputs of the closed loop: unbalance, hydraulic force, sensor noise, runout.

:class:`DisturbanceGenerator` produces the six disturbance inputs of
:data:`amb_env.channels.INPUTS` for one run, ``f_imp_x, f_imp_y`` [N] (force at the
impeller) and ``n_sens_x1 .. n_sens_y2`` [m] (additive at the displacement sensors).
Every default is an estimate (reasoning in ``docs/physics_parameters.md``, section 11):

==========================  ====================================================  ===============
component                   model                                                 default
==========================  ====================================================  ===============
unbalance (1x)              ``F = m U_g Omega`` rotating (``x cos, y sin``) at    G6.3: ``U_g =
                            the impeller, ``m`` = total rotor mass, i.e.          6.3 mm/s``
                            ``e = U_g / Omega`` (ISO 21940-11 grade)          (~38 N, rig A)
hydraulic (broadband)       white noise through a 4th-order Butterworth low-pass  3 N RMS at the
                            (``hydraulic_band_hz``), scaled ``(n / n_n)^2 (1 +    nominal point
                            2 (Q / Q_n - 1)^2)`` (affinity law; grows away from
                            best-efficiency flow), independent in x and y
sensor noise                white, ``rig.sensor.noise_rms`` per channel           0.3 um RMS
runout                      ``rig.sensor.runout`` at 1x, half of it at 2x,        2 um at 1x
                            rotating per sensor plane (``x cos, y sin``), phases
                            fixed per run
blade pass, mains pickup    tonal lines at ``z n`` (impeller force) and at 50 Hz  2 N; 0.1 um,
                            and harmonics (sensors, current measurement):         5 mA at 50 Hz
                            :mod:`amb_env.sim.tones`
==========================  ====================================================  ===============

**Fault-dependent levels.** The liquid-borne parts (broadband hydraulic force, blade
pass) follow the plant: a generator takes the run's plant schedule (``schedule``: the
``(sample, (state, severity))`` list of :func:`amb_env.sim.rig_simulator.plant_schedule`,
the staircase the plant itself steps through) and, per entry, scales them by
:func:`amb_env.model.hydraulics.hydraulic_factor` of the faulted parameters from that
sample on: a dry run lowers them with the liquid fill ``1 - s``, wear moves them on the
pump curve. Records (:class:`~amb_env.sim.rig_simulator.RigSimulator`) and the
environment (:class:`~amb_env.envs.core.PumpBatch`) pass the same schedule, so both see
the same disturbances.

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

from collections.abc import Sequence
from functools import cache, lru_cache

import numba
import numpy as np
import scipy.signal

from amb_env.model.faults import apply_fault
from amb_env.model.hydraulics import hydraulic_factor
from amb_env.model.rigs import OperatingPoint, RigParams
from amb_env.sim._pcg64 import fill_standard_normal, get_state, set_state, standard_normal
from amb_env.sim.disturbance_config import DisturbanceConfig
from amb_env.sim.tones import blade_pass_amplitude, mains_table

__all__ = ["DisturbanceConfig", "DisturbanceGenerator", "generate_batch", "hydraulic_rms",
           "unbalance_force"]

N_DISTURBANCES = 6  # f_imp_x, f_imp_y, n_sens_x1, n_sens_y1, n_sens_x2, n_sens_y2
N_PERIODIC = 6  # periodic rows: cos, sin of 1x, 2x and of the blade-pass order
ANCHOR = 500  # samples between exact evaluations of the rotating phasor
N_MAINS_PHASES = 20  # mains harmonics whose phases are drawn per run (DisturbanceConfig allows up to 20)
NO_LEVEL = np.iinfo(np.int64).max  # start sample of an unused level slot
#: A level schedule: ``(first sample, (fault state, plant severity))``, sorted, from sample 0.
Schedule = Sequence[tuple[int, tuple[str, float]]]


_MASS: dict[int, tuple[RigParams, float]] = {}


def rotor_mass(params: RigParams) -> float:
    """Total rotor mass: shaft elements plus rigid disks [kg] (remembered per params object;
    hashing the nested frozen parameters would cost more than the sum)."""
    hit = _MASS.get(id(params))
    if hit is None or hit[0] is not params:
        hit = _MASS[id(params)] = (params, float(sum(e.mass for e in params.elements)
                                                 + sum(d.mass for d in params.disks)))
    return hit[1]


def unbalance_force(params: RigParams, speed_rpm: float, grade_mm_s: float = 6.3) -> float:
    """Amplitude of the 1x unbalance force ``m e Omega^2 = m U_g Omega`` [N]."""
    omega = 2 * np.pi * speed_rpm / 60.0
    return rotor_mass(params) * grade_mm_s * 1e-3 * omega


def hydraulic_rms(params: RigParams, op: OperatingPoint, rms_nominal_n: float) -> float:
    """Hydraulic force RMS per direction at an operating point [N].

    ``F_rms = F_n hydraulic_factor(params, op)`` (:func:`amb_env.model.hydraulics.hydraulic_factor`):
    ``F_n (rho / rho_ref) (n / n_n)^2 (1 + 2 (Q_imp / Q_n - 1)^2) f``, the affinity law
    (force ~ rho n^2 D^4), a rise away from best-efficiency flow (recirculation at part
    load, impeller-volute interaction at over-load; an estimate, +200 % at 0 and 2 Q_n),
    the impeller flow ``Q_imp`` (the delivered flow plus a worn seal's extra leakage) and
    the liquid fill ``f`` (dry run); the density ratio of :mod:`amb_env.model.water` only
    away from the reference water temperature. ``params`` carries the fault.
    """
    return rms_nominal_n * hydraulic_factor(params, op)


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
def _generate_run(state: np.ndarray, out: np.ndarray, sos: np.ndarray, zi: np.ndarray, start: int,
                  omega_dt: float, rot: np.ndarray, order: int, seg_start: np.ndarray, seg_gain: np.ndarray,
                  seg_coef: np.ndarray, mains: np.ndarray) -> None:
    """One run's disturbances for samples ``start ..``, into ``out`` (n, 6): :func:`run_into`
    with the rotation table ``rot`` (complex)."""
    run_into(state, out, sos, zi, start, omega_dt, rot.real.copy(), rot.imag.copy(), order, seg_start,
             seg_gain, seg_coef, mains)


@numba.njit(inline="always")
def run_into(state: np.ndarray, out: np.ndarray, sos: np.ndarray, zi: np.ndarray, start: int, omega_dt: float,
             rc: np.ndarray, rs: np.ndarray, order: int, seg_start: np.ndarray, seg_gain: np.ndarray,
             seg_coef: np.ndarray, mains: np.ndarray) -> None:
    """One run's disturbances for samples ``start ..``, into ``out`` (n, 6), in one pass
    (the body of the numba kernels, inlined into each).

    Per sample: six standard normals from the PCG64 ``state`` (uint64[4], advanced in
    place; :mod:`amb_env.sim._pcg64`: the values of ``rng.standard_normal((n, 6))``), the first two
    through the SOS low-pass (state ``zi`` (sections, 2, 2) carried, transposed direct
    form II as :func:`scipy.signal.sosfilt`), times the level's gain, plus the periodic
    terms ``coef`` (6, 6) @ (cos, sin of 1x, 2x and of the blade-pass ``order``), plus
    the mains table row ``mains[k mod P]``. Level ``l`` (gain ``seg_gain[l]``, ``coef =
    seg_coef[l]``) holds from sample ``seg_start[l]`` on (:data:`NO_LEVEL`: unused slot).
    ``e^{j phi_k}``, ``phi_k = omega_dt k``, is ``e^{j phi_a} (rc + j rs)[k - a]`` with the
    anchor ``a = k - k % ANCHOR``, so every value depends on the absolute index alone.
    """
    n_anchor = rc.shape[0]
    j = start % n_anchor
    phi = omega_dt * (start - j)
    ac, as_ = np.cos(phi), np.sin(phi)
    n_seg, seg = seg_start.shape[0], 0
    while seg + 1 < n_seg and seg_start[seg + 1] <= start:
        seg += 1
    nxt = seg_start[seg + 1] if seg + 1 < n_seg else NO_LEVEL
    period = mains.shape[0]
    m = start % period
    hi, lo, inc_hi, inc_lo = state[0], state[1], state[2], state[3]
    for k in range(out.shape[0]):
        if start + k >= nxt:
            seg += 1
            nxt = seg_start[seg + 1] if seg + 1 < n_seg else NO_LEVEL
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
        cz, sz = c, s
        for _ in range(order - 1):
            cz, sz = cz * c - sz * s, sz * c + cz * s
        g, p = seg_gain[seg], seg_coef[seg]
        for ch in range(N_DISTURBANCES):
            out[k, ch] = out[k, ch] * g[ch] + (p[0, ch] * c + p[1, ch] * s + p[2, ch] * c2 + p[3, ch] * s2
                                               + p[4, ch] * cz + p[5, ch] * sz) + mains[m, ch]
        j += 1
        m += 1
        if m == period:
            m = 0
    state[0], state[1] = hi, lo


def _real_form(coefs: Sequence[np.ndarray]) -> np.ndarray:
    """Rows (cos, sin) per complex term ``a e^{j w t}``, columns the 6 inputs: channel
    pair (x, y) of the term is (Re, Im) = (a_r cos - a_i sin, a_i cos + a_r sin)."""
    P = np.zeros((2 * len(coefs), N_DISTURBANCES))
    for h, coef in enumerate(coefs):
        P[2 * h, 0::2], P[2 * h + 1, 0::2] = coef.real, -coef.imag
        P[2 * h, 1::2], P[2 * h + 1, 1::2] = coef.imag, coef.real
    return P


class DisturbanceGenerator:
    """The six disturbance inputs of one run, block after block (and the current pickup).

    Parameters
    ----------
    params : RigParams
        Rig (rotor mass, sensor noise and runout, nominal point, blade count), healthy.
    op : OperatingPoint
        Speed [rpm] and flow [m^3/h], constant over the run.
    config : DisturbanceConfig
        Components and strengths.
    seed : int or numpy.random.SeedSequence
        Seed of the run; phases and the noise stream derive from it.
    fs : float
        Sample rate [Hz].
    schedule : sequence of (int, (str, float)), optional
        The run's plant schedule (module docstring); default: healthy throughout.
    """

    def __init__(self, params: RigParams, op: OperatingPoint, config: DisturbanceConfig,
                 seed: int | np.random.SeedSequence, fs: float = 1e4, schedule: Schedule | None = None) -> None:
        self.params, self.op, self.config, self.fs = params, op, config, float(fs)
        if not (isinstance(params.blade_count, int) and 1 <= params.blade_count <= 20):
            raise ValueError(f"RigParams.blade_count = {params.blade_count!r}: must be a whole number in 1..20")
        self._seq = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        phase_seq, self._noise_seq = self._seq.spawn(2)  # children fixed once: rewind reuses them
        phase_rng = np.random.default_rng(phase_seq)
        phases = phase_rng.uniform(0, 2 * np.pi, 5)
        bp_phase = phase_rng.uniform(0, 2 * np.pi)  # drawn after the first five: those do not move
        mains_phases = phase_rng.uniform(0, 2 * np.pi, (N_MAINS_PHASES, 8))
        if config.unbalance_phase_rad is not None:
            phases[0] = config.unbalance_phase_rad
        if config.runout_phase_rad is not None:
            phases[1:] = config.runout_phase_rad
        self.omega = 2 * np.pi * op.speed_rpm / 60.0
        self.order = params.blade_count if config.blade_pass else 1
        self.f_unbalance = unbalance_force(params, op.speed_rpm, config.balance_grade_mm_s)
        s = params.sensor
        self.noise_rms = s.noise_rms if config.noise_rms_m is None else config.noise_rms_m
        self.runout = s.runout if config.runout_m is None else config.runout_m
        self.sos, self.sos_gain = _lowpass(config.hydraulic_band_hz, self.fs)
        # complex amplitudes x + j y of the 1x and 2x terms: impeller force, plane 1, plane 2
        self.coef1, self.coef2 = np.zeros(3, complex), np.zeros(3, complex)
        if config.unbalance:
            self.coef1[0] = self.f_unbalance * np.exp(1j * phases[0])
        if config.runout:
            self.coef1[1:] = self.runout * np.exp(1j * phases[1:3])
            self.coef2[1:] = self.runout * config.runout_2x_ratio * np.exp(1j * phases[3:5])
        self._bp_phasor = np.exp(1j * bp_phase)
        self.schedule = [(0, ("reference", 0.0))] if schedule is None else [(int(k), key) for k, key in schedule]
        levels = [self._level(state, sev) for _, (state, sev) in self.schedule]
        self.seg_start = np.array([k for k, _ in self.schedule], np.int64)
        if self.seg_start.size == 0 or self.seg_start[0] != 0 or np.any(np.diff(self.seg_start) <= 0):
            raise ValueError(f"DisturbanceGenerator.schedule = {schedule!r}: must start at sample 0 and increase")
        self.seg_gain = np.array([g for g, _ in levels])
        self.seg_coef = np.array([p for _, p in levels])
        # level 0 as the attributes of the healthy run (tests, seek)
        self.gain, self.periodic_coefficients = self.seg_gain[0], self.seg_coef[0]
        self.f_hydraulic_rms = hydraulic_rms(params, op, config.hydraulic_rms_n)
        sensors, self.current_table = mains_table(config, self.fs, mains_phases)
        self.mains = np.zeros((sensors.shape[0], N_DISTURBANCES))
        self.mains[:, 2:] = sensors
        self.rotation = _rotation(self.omega / self.fs)  # e^{j Omega n dt}, n < ANCHOR
        self.rewind()

    def _level(self, state: str, severity: float) -> tuple[np.ndarray, np.ndarray]:
        """Gains (6,) and periodic coefficients (6, 6) of the plant level ``(state, severity)``."""
        cfg, op = self.config, self.op
        faulted = self.params if state == "reference" else apply_fault(self.params, state, severity)
        # gains of the white streams; 0 when off (streams are drawn anyway, so switching
        # one component off leaves the others bit-identical)
        gain = np.zeros(N_DISTURBANCES)
        gain[:2] = hydraulic_rms(faulted, op, cfg.hydraulic_rms_n) / self.sos_gain if cfg.hydraulic else 0.0
        gain[2:] = self.noise_rms if cfg.sensor_noise else 0.0
        bp = np.zeros(3, complex)
        if cfg.blade_pass:
            bp[0] = blade_pass_amplitude(faulted, op, cfg.blade_pass_n) * self._bp_phasor
        return gain, _real_form((self.coef1, self.coef2, bp))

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
        _generate_run(self._pcg, out, self.sos, self.zi[0], start, self.omega / self.fs, self.rotation,
                      self.order, self.seg_start, self.seg_gain, self.seg_coef, self.mains)
        self.position += out.shape[0]
        return out

    def current_pickup(self, n_samples: int, start_sample: int) -> np.ndarray:
        """Mains pickup on the current measurement of samples ``start_sample ..`` [A], (n, 4)
        (added to the recorded control currents; not a closed-loop input)."""
        table = self.current_table
        return table[(int(start_sample) + np.arange(int(n_samples))) % table.shape[0]]

    def seek(self, start_sample: int) -> None:
        """Move the random stream to ``start_sample`` (rewind, or draw and discard)."""
        if start_sample < self.position:
            self.rewind()
        while self.position < start_sample:  # skip ahead in bounded chunks
            self.white(min(start_sample - self.position, 100_000))

    def white(self, n: int) -> np.ndarray:
        """Next ``n`` samples of the random parts, scaled by the first level's gains, shape (n, 6)."""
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

