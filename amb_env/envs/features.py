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
* ``raw`` (12, 500 / decimation): the block's test signal / amplitude, displacement /
  10 um and current / 1 A, block-averaged; clipped to ±100.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from amb_env.constants import BLOCK
from amb_env.envs.config import EnvConfig
from detectors.synchronous import SynchronousBank

MM_BOUND, TF_BOUND, RAW_BOUND = 10.0, 20.0, 100.0
MM_SCALE_M = 0.3e-6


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
    """

    def __init__(self, cfg: EnvConfig, extractor, test_block: np.ndarray, n_runs: int) -> None:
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
                             if "current_factor" in cfg.features else None)
        self.set_test_block(test_block, extractor.freqs)

    def set_test_block(self, test_block: np.ndarray, freqs) -> None:
        """Use another test signal (active diagnosis) and transfer-factor frequencies."""
        self.bank.set_test_signal(test_block, freqs)
        if self.current_bank is not None:
            self.current_bank.set_test_signal(test_block, freqs)
        Href = self.bank.models[0].frequency_response(np.array(self.bank.freqs))[:, :4, :4]
        self.tf_scale = np.abs(np.diagonal(Href, axis1=1, axis2=2)).ravel()  # (n_freq * 4,)

    def reset_runs(self, runs: np.ndarray, speed_rpm: np.ndarray) -> None:
        """New episodes: restart the synchronous average, set the speed harmonics."""
        for bank in (self.bank, self.current_bank):
            if bank is not None:
                bank.reset(runs)
                bank.set_speed(runs, speed_rpm)

    def space(self) -> spaces.Dict:
        d: dict[str, spaces.Space] = {}
        if "multi_model" in self.cfg.features:
            d["multi_model"] = spaces.Box(-MM_BOUND, MM_BOUND, (4 * self.n_models,), np.float32)
        if "transfer_factor" in self.cfg.features:
            d["transfer_factor"] = spaces.Box(-TF_BOUND, TF_BOUND, (2 * self.tf_scale.size,), np.float32)
        if "current_factor" in self.cfg.features:
            d["current_factor"] = spaces.Box(-TF_BOUND, TF_BOUND, (2 * self.tf_scale.size,), np.float32)
        if "raw" in self.cfg.features:
            d["raw"] = spaces.Box(-RAW_BOUND, RAW_BOUND, (12, self.n_raw), np.float32)
        return spaces.Dict(d)

    def compute(self, u: np.ndarray, x: np.ndarray, i: np.ndarray | None,
                runs: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Features of a batch of blocks of ``runs`` (default all), float32, fresh arrays.

        ``i`` (coil currents [A]) is needed by the ``"raw"`` and ``"current_factor"`` features
        only (else None).
        """
        std, T = self.bank.step(x, runs)
        out = {}
        if "multi_model" in self.cfg.features:
            s = std.reshape(x.shape[0], -1)
            out["multi_model"] = np.clip(np.log(np.maximum(s, 1e-30) / MM_SCALE_M), -MM_BOUND, MM_BOUND)
        if "transfer_factor" in self.cfg.features:
            out["transfer_factor"] = self._factor(T.reshape(x.shape[0], -1) / self.tf_scale)
        needs_i = [f for f in ("raw", "current_factor") if f in self.cfg.features]
        if needs_i and i is None:
            raise ValueError(f"FeatureMap.compute: features include {needs_i[0]!r} but i (coil currents [A]) is "
                             f"None; pass out['i'] of a PumpBatch built with {needs_i[0]!r} in EnvConfig.features")
        if self.current_bank is not None and i is not None:
            out["current_factor"] = self._factor(self.current_bank.step(i, runs)[1].reshape(x.shape[0], -1))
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
