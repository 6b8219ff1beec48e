"""The disturbance generators of a batch of runs, advanced by one kernel call per block.

:class:`DisturbanceBatch` holds, row by row, everything the disturbance kernel of
:mod:`amb_env.sim.disturbances` carries for one run (PCG64 state, low-pass state, gains,
rotation table, periodic coefficients, position), loaded from a
:class:`~amb_env.sim.disturbances.DisturbanceGenerator` when an episode starts. One call of
:meth:`DisturbanceBatch.generate_into` then writes the next block of any set of rows,
each at its own position, into the caller's array. Row ``r`` gives exactly what its
generator's :meth:`~amb_env.sim.disturbances.DisturbanceGenerator.generate_into` would (the
same kernel body per row), without a Python call and a numba dispatch per run and block,
and without a chunk buffer to copy from.
"""

from __future__ import annotations

import numba
import numpy as np

from amb_env.sim.disturbances import ANCHOR, N_DISTURBANCES, DisturbanceGenerator, run_into

__all__ = ["DisturbanceBatch"]


@numba.njit(cache=True, nogil=True)
def _generate_rows(rows: np.ndarray, out: np.ndarray, state: np.ndarray, sos: np.ndarray, zi: np.ndarray,
                   gain: np.ndarray, position: np.ndarray, omega_dt: np.ndarray, rc: np.ndarray,
                   rs: np.ndarray, coef: np.ndarray) -> None:
    """``out[j]`` (n, 6) <- the next ``n`` samples of row ``rows[j]``; positions advance."""
    for j in range(rows.size):
        r = rows[j]
        run_into(state[r], out[j], sos, zi[r], gain[r], position[r], omega_dt[r], rc[r], rs[r], coef[r])
        position[r] += out.shape[1]


class DisturbanceBatch:
    """Disturbance streams of ``n_runs`` runs (see module docstring).

    Parameters
    ----------
    n_runs : int
        Rows.
    """

    def __init__(self, n_runs: int) -> None:
        n = int(n_runs)
        self.sos: np.ndarray | None = None  # shared low-pass (one DisturbanceConfig per batch)
        self.state = np.zeros((n, 4), np.uint64)
        self.zi = np.zeros((n, 0, 2, 2))
        self.gain = np.zeros((n, N_DISTURBANCES))
        self.position = np.zeros(n, np.int64)
        self.omega_dt = np.zeros(n)
        self.rot_re = np.zeros((n, ANCHOR))
        self.rot_im = np.zeros((n, ANCHOR))
        self.coef = np.zeros((n, 4, N_DISTURBANCES))

    def load(self, row: int, gen: DisturbanceGenerator) -> None:
        """Take over ``gen``'s stream at its current position into ``row`` (``gen`` itself
        is not advanced by this batch).

        Raises
        ------
        ValueError
            If ``gen``'s hydraulic low-pass differs from the batch's (one
            ``DisturbanceConfig.hydraulic_band_hz`` and sample rate per batch).
        """
        if self.sos is None:
            self.sos = gen.sos.copy()
            self.zi = np.zeros((self.state.shape[0], *gen.zi.shape[1:]))
        elif not np.array_equal(self.sos, gen.sos):
            raise ValueError("DisturbanceBatch.load: the generator's hydraulic low-pass differs from "
                             "the batch's; use one DisturbanceConfig and fs per batch")
        self.state[row] = gen.pcg_state
        self.zi[row] = gen.zi[0]
        self.gain[row] = gen.gain
        self.position[row] = gen.position
        self.omega_dt[row] = gen.omega / gen.fs
        self.rot_re[row], self.rot_im[row] = gen.rotation.real, gen.rotation.imag
        self.coef[row] = gen.periodic_coefficients

    def generate_into(self, out: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Fill ``out`` (len(rows), n_samples, 6), float64, with the next ``n_samples`` of
        each row in ``rows`` (each from its own position); returns ``out``."""
        if self.sos is None:
            raise RuntimeError("DisturbanceBatch.generate_into before any load()")
        rows = np.ascontiguousarray(rows, dtype=np.int64)
        if out.ndim != 3 or out.shape[0] != rows.size or out.shape[2] != N_DISTURBANCES or out.dtype != np.float64:
            raise ValueError(f"DisturbanceBatch.generate_into: out must be float64 of shape ({rows.size}, n, 6)")
        _generate_rows(rows, out, self.state, self.sos, self.zi, self.gain, self.position, self.omega_dt,
                       self.rot_re, self.rot_im, self.coef)
        return out
