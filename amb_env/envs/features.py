"""Observation features of the environment, from the paper's fitted detectors.

The detectors see only what a rig records (test signal and displacements). They are
fitted once per rig by :func:`amb_env.envs.extractor.build_default_extractor` on simulated
training data (identified model bank, balancing filter ``W``, significant frequencies)
and cached on disk. The environment evaluates them per block, without state carried
between blocks, so that every episode (and every sub-environment of a vector env) is
independent of the others:

Both paper features are computed on the *synchronous average* of the last
``average_blocks`` blocks (the test signal is periodic in the block, so its response adds
coherently while unbalance, hydraulic forces and noise average down), and on the DFT
bins of the test signal away from the speed harmonics (1x, 2x, 3x +- 25 Hz: the bank
models predict the test response only, so the unbalance and runout lines would mask
every model difference). The blade-pass line ``z n`` and the mains lines (50 Hz and
harmonics) are fitted and removed with the speed harmonics, and the test bins on a mains
harmonic (100, 200, 300 Hz) are left out (:mod:`detectors.harmonics`,
:func:`amb_env.envs.extractor.pipeline_config`). The average is per episode and restarts
at reset.

* ``multi_model`` (16,): for bank model ``i`` (reference, dry_run, wear, loose_nut) and
  axis ``a``, the std of the balanced residual ``W (y - yhat_i)``, with ``yhat_i`` the
  model's periodic steady-state response to the test signal. The balancing filter acts
  as a circular convolution over the block (exact for the periodic test response), so
  by Parseval the std is a weighted sum over the DFT bins. Entry ``4 i + a`` holds
  ``log(std / 0.3 um)`` (0.3 um: the sensor noise RMS), clipped to ±10.
* ``transfer_factor`` (16,): the Goertzel transfer factors ``Y_a(f) / U_a(f)`` at the
  two significant frequencies on the 4 axes (paper eq. 7-8), divided by the identified
  reference model's ``|H_aa(f)|``, as ``[Re..., Im...]`` or ``[|T|..., angle/pi...]``;
  clipped to ±20.
* ``current_factor`` (16,), opt-in: the transfer factors ``I_a(f) / U_a(f)`` from the test
  signal to the measured coil current at the same two frequencies [A/A] (no reference
  scale: the ratio is dimensionless and of order 1), same format and clip. A rig measures
  the coil currents (the amplifiers' current monitors). With ``transfer_factor`` it gives
  the displacement-to-current ratio ``Y / I``, the plant as seen through the probes, which
  a probe's gain or a coil's force constant scales and the controller cannot hide (at
  20 Hz the loop holds ``Y / U`` near ``1 / C``, whatever the gain: issue 20).
* ``coil_impedance`` (16,), opt-in: each coil's impedance as its amplifier sees it, relative
  to the model's, at the same two frequencies: ``Z_a(f) / Z_nom(f)`` [-], same format and clip
  (1 + 0j on the model the detectors were built on). A proportional current loop drives its coil
  with ``v = Kp (i_ref - i)``; in the first-order amplifier ``v / i = s L`` exactly and its
  bandwidth is ``w = Kp / L``, so the ratio is ``L' / L = w_nom / w'`` (a shorted coil:
  ``1 - 0.2 s``, :mod:`amb_env.model.component_faults`), with ``w'`` identified at each line
  from the sampled amplifier ``G_a = I_a / I_ref,a`` (:meth:`CoilModel.impedance_ratio`).
  The current reference is not recorded separately: at a test line of the periodic steady
  state it is ``I_ref,a = U_a + (D K)_a Y_a`` (the test signal plus the digital controller's
  output on the measured displacement, ``K`` the model's controller, ``D`` its computation
  delay; both diagonal per axis), so ``G_a = T_i,a / (1 + (D K)_a T_x,a)`` from the two factors
  above. ``D K`` is the controller of the run's own plant (:meth:`FeatureMap.reset_runs`: in the
  fleet world the unit's, whose computation delay is a tolerance, 1 or 2 samples), so ``I_ref``
  is the reference that unit's controller produced, which a rig's controller logs: exact on
  every unit (test ``tests/test_coil_short.py``). With the model's ``D K`` instead (the tenth
  session's feature) it was biased on every unit whose delay differs from the model's.
  Nothing but the amplifier and the coil moves it.
* ``raw`` (12, 500 / decimation): the block's test signal / amplitude, displacement /
  10 um and current / 1 A, block-averaged; clipped to ±100.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from amb_env.constants import BLOCK
from amb_env.envs.config import EnvConfig
from amb_env.model.components import ControllerParams
from amb_env.model.rigs import RigParams
from detectors.synchronous import SynchronousBank

MM_BOUND, TF_BOUND, RAW_BOUND = 10.0, 20.0, 100.0
MM_SCALE_M = 0.3e-6
#: Features computed from the coil currents' transfer factors.
CURRENT_FEATURES = {"current_factor", "coil_impedance"}


def _model_params(cfg: EnvConfig) -> RigParams:
    from amb_env.envs.resources import plant_params

    return plant_params(cfg)


class CoilModel:
    """What ``coil_impedance`` needs of the detectors' model: its controller ``D K`` and
    amplifier at the test lines (module docstring).

    Raises
    ------
    ValueError
        The model's amplifier is ideal (``amplifier.bandwidth_hz = None``): its coil
        impedance has no reference to divide by.
    """

    def __init__(self, params: RigParams) -> None:
        amp = params.amplifier
        if amp.bandwidth_hz is None:
            raise ValueError(f"features include 'coil_impedance' but rig {params.name}'s amplifier is ideal "
                             "(amplifier.bandwidth_hz = None): there is no coil impedance to compare with; "
                             "drop 'coil_impedance' or give the amplifier a bandwidth")
        self.controller, self.gain = params.controller, float(amp.gain)
        self.w = 2 * np.pi * float(amp.bandwidth_hz)
        self.freqs = np.zeros(0)
        self._dk: dict[ControllerParams, np.ndarray] = {}
        self._run_c: dict[int, ControllerParams] = {}  # run -> its plant's controller, set at reset
        self._run_dk: dict[int, np.ndarray] = {}  # run -> that controller's (D K) at the lines

    def set_freqs(self, freqs: np.ndarray) -> None:
        """The lines ``freqs`` [Hz]: ``z`` and the model's ``(D K)_a(z)`` there, (n_freq * 4,)."""
        self.freqs = np.asarray(freqs, float)
        self._dk = {}
        z = np.exp(2j * np.pi * self.freqs * self.controller.dt)
        self.dk = self.controller_dk(self.controller)
        self.z = np.repeat(z, 4)
        self._run_dk = {r: self.controller_dk(c) for r, c in self._run_c.items()}  # at the new lines

    def controller_dk(self, c: ControllerParams) -> np.ndarray:
        """``(D K)_a`` of controller ``c`` at the lines, (n_freq * 4,) [A/m] (memoised per controller)."""
        if c not in self._dk:
            from amb_env.model.controller import controller_block, delay_block

            if c.dt != self.controller.dt:
                raise ValueError(f"coil_impedance: a run's controller samples at dt = {c.dt} s, the model's at "
                                 f"{self.controller.dt} s; the sampled amplifier needs one rate")
            K, D = controller_block(c), delay_block(c)
            z = np.exp(2j * np.pi * self.freqs * c.dt)
            self._dk[c] = np.concatenate([np.diagonal(D(zk) @ K(zk)) for zk in z])
        return self._dk[c]

    def set_run_controllers(self, runs: np.ndarray, controllers: list[ControllerParams]) -> None:
        """The controllers the plants of ``runs`` run (their ``D K`` enters :meth:`impedance_ratio`)."""
        for r, c in zip(np.asarray(runs).tolist(), controllers, strict=True):
            self._run_c[int(r)] = c
            self._run_dk[int(r)] = self.controller_dk(c)  # looked up here, not at every step

    def run_dk(self, runs: np.ndarray) -> np.ndarray:
        """``(D K)`` of each run's controller (the model's for a run without one), (runs, n_freq * 4)."""
        return np.stack([self._run_dk.get(int(r), self.dk) for r in runs])

    def impedance_ratio(self, Tx: np.ndarray, Ti: np.ndarray, dk: np.ndarray | None = None) -> np.ndarray:
        """``Z / Z_nom = L' / L`` from the test -> displacement ``Tx`` [m/A] and test -> current
        ``Ti`` [A/A] factors (runs, n_freq * 4); ``dk``: the runs' ``(D K)`` (:meth:`run_dk`,
        default the model's controller).

        The sampled amplifier is ``G = k_SR (1 - a) / (z - a)``, ``a = exp(-w dt)`` (zero-order
        hold on ``k_SR w / (s + w)``), so one line gives ``a = (k_SR - G z) / (k_SR - G)`` and
        ``w = -ln(a) / dt``; ``w ~ 1 / L`` for a proportional current loop, so the ratio is
        ``w_nom / w = ln(a_nom) / ln(a)`` (complex with noise; real on a first-order amplifier).
        """
        g = Ti / (1 + (self.dk if dk is None else dk) * Tx)
        den = self.gain - g
        a = (self.gain - g * self.z) / np.where(np.abs(den) > 1e-12, den, 1e-12)
        log_a = np.log(np.where(np.abs(a) > 1e-12, a, 1e-12))
        return -self.w * self.controller.dt / np.where(np.abs(log_a) > 1e-12, log_a, 1e-12)


class FeatureMap:
    """Turns a batch of blocks into normalised float32 observations.

    Parameters
    ----------
    cfg : EnvConfig
    extractor : detectors.pipeline.FeatureExtractor
        Fitted detectors (``models``, ``balancing``, ``freqs``).
    test_block : ndarray, shape (500, 4)
        One period of the test signal [A].
    n_runs : int
        Episodes kept in parallel.
    params : RigParams, optional
        The model the detectors were built on (its controller and amplifier enter
        ``coil_impedance``); default that of ``cfg`` (:func:`amb_env.envs.resources.plant_params`).
    """

    def __init__(self, cfg: EnvConfig, extractor, test_block: np.ndarray, n_runs: int,
                 params: RigParams | None = None) -> None:
        self.cfg = cfg
        c = extractor.config  # the speed orders (blade pass included) and mains lines it was fitted with
        self.bank = SynchronousBank(list(extractor.models.values()), extractor.balancing, test_block,
                                    extractor.freqs, n_runs=n_runs, n_avg=cfg.average_blocks,
                                    harmonics=c.harmonics, lines_hz=c.lines_hz, ls_guard_hz=c.guard_hz)
        self.n_models = len(self.bank.models)
        self.n_raw = BLOCK // cfg.raw_decimation
        # the currents' own synchronous average (same window and harmonic fit; its residuals are unused)
        self.current_bank = (SynchronousBank(self.bank.models[:1], None, test_block, extractor.freqs,
                                             n_runs=n_runs, n_avg=cfg.average_blocks, harmonics=c.harmonics,
                                             lines_hz=c.lines_hz, ls_guard_hz=c.guard_hz)
                             if CURRENT_FEATURES & set(cfg.features) else None)
        self.coil = CoilModel(params if params is not None else _model_params(cfg)) \
            if "coil_impedance" in cfg.features else None
        self.set_test_block(test_block, extractor.freqs)

    def set_test_block(self, test_block: np.ndarray, freqs) -> None:
        """Use another test signal (active diagnosis) and transfer-factor frequencies."""
        self.bank.set_test_signal(test_block, freqs)
        if self.current_bank is not None:
            self.current_bank.set_test_signal(test_block, freqs)
        Href = self.bank.models[0].frequency_response(np.array(self.bank.freqs))[:, :4, :4]
        self.tf_scale = np.abs(np.diagonal(Href, axis1=1, axis2=2)).ravel()  # (n_freq * 4,)
        if self.coil is not None:
            self.coil.set_freqs(np.array(self.bank.freqs))

    def reset_runs(self, runs: np.ndarray, speed_rpm: np.ndarray,
                   controllers: list[ControllerParams] | None = None) -> None:
        """New episodes: restart the synchronous average, set the speed harmonics; ``controllers``:
        the controller of each run's plant (``coil_impedance`` uses it; default the model's)."""
        for bank in (self.bank, self.current_bank):
            if bank is not None:
                bank.reset(runs)
                bank.set_speed(runs, speed_rpm)
        if self.coil is not None:
            self.coil.set_run_controllers(runs, controllers if controllers is not None
                                          else [self.coil.controller] * len(np.asarray(runs)))

    def space(self) -> spaces.Dict:
        d: dict[str, spaces.Space] = {}
        if "multi_model" in self.cfg.features:
            d["multi_model"] = spaces.Box(-MM_BOUND, MM_BOUND, (4 * self.n_models,), np.float32)
        if "transfer_factor" in self.cfg.features:
            d["transfer_factor"] = spaces.Box(-TF_BOUND, TF_BOUND, (2 * self.tf_scale.size,), np.float32)
        for key in ("current_factor", "coil_impedance"):
            if key in self.cfg.features:
                d[key] = spaces.Box(-TF_BOUND, TF_BOUND, (2 * self.tf_scale.size,), np.float32)
        if "raw" in self.cfg.features:
            d["raw"] = spaces.Box(-RAW_BOUND, RAW_BOUND, (12, self.n_raw), np.float32)
        return spaces.Dict(d)

    def compute(self, u: np.ndarray, x: np.ndarray, i: np.ndarray | None,
                runs: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Features of a batch of blocks of ``runs`` (default all), float32, fresh arrays.

        ``i`` (coil currents [A]) is needed by the ``"raw"``, ``"current_factor"`` and
        ``"coil_impedance"`` features only (else None).
        """
        std, T = self.bank.step(x, runs)
        out = {}
        if "multi_model" in self.cfg.features:
            s = std.reshape(x.shape[0], -1)
            out["multi_model"] = np.clip(np.log(np.maximum(s, 1e-30) / MM_SCALE_M), -MM_BOUND, MM_BOUND)
        if "transfer_factor" in self.cfg.features:
            out["transfer_factor"] = self._factor(T.reshape(x.shape[0], -1) / self.tf_scale)
        needs_i = [f for f in ("raw", *CURRENT_FEATURES) if f in self.cfg.features]
        if needs_i and i is None:
            raise ValueError(f"FeatureMap.compute: features include {needs_i[0]!r} but i (coil currents [A]) is "
                             f"None; pass out['i'] of a PumpBatch built with {needs_i[0]!r} in EnvConfig.features")
        if self.current_bank is not None and i is not None:
            Ti = self.current_bank.step(i, runs)[1].reshape(x.shape[0], -1)
            if "current_factor" in self.cfg.features:
                out["current_factor"] = self._factor(Ti)
            if self.coil is not None:
                r = np.arange(x.shape[0]) if runs is None else np.asarray(runs)
                out["coil_impedance"] = self._factor(self.coil.impedance_ratio(T.reshape(x.shape[0], -1), Ti,
                                                                            self.coil.run_dk(r)))
        if "raw" in self.cfg.features:
            q = self.cfg.raw_decimation
            sig = np.concatenate([u / self.cfg.test_amplitude_a, x / 1e-5, i], axis=-1)  # (runs, N, 12)
            dec = sig.reshape(sig.shape[0], self.n_raw, q, 12).mean(axis=2)
            out["raw"] = np.clip(np.swapaxes(dec, 1, 2), -RAW_BOUND, RAW_BOUND)
        return {k: v.astype(np.float32) for k, v in out.items()}

    def _factor(self, T: np.ndarray) -> np.ndarray:
        """Complex transfer factors (runs, n) as ``[Re, Im]`` or ``[|T|, angle/pi]``, clipped."""
        if self.cfg.tf_format == "re_im":
            v = np.concatenate([T.real, T.imag], axis=-1)
        else:
            v = np.concatenate([np.abs(T), np.angle(T) / np.pi], axis=-1)
        return np.clip(v, -TF_BOUND, TF_BOUND)
