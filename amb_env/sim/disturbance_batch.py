"""The disturbance generators of a batch of runs, advanced by one kernel call per block.

:class:`DisturbanceBatch` holds, row by row, everything the disturbance kernel of
:mod:`amb_env.sim.disturbances` carries for one run (PCG64 state, low-pass state, the
levels of its plant schedule (gains, periodic coefficients), rotation table, blade-pass
order, mains tables, position), loaded from a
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

from amb_env.sim.disturbances import ANCHOR, N_DISTURBANCES, N_PERIODIC, NO_LEVEL, DisturbanceGenerator, run_into

__all__ = ["DisturbanceBatch"]


@numba.njit(cache=True, nogil=True)
def _generate_rows(rows: np.ndarray, out: np.ndarray, state: np.ndarray, sos: np.ndarray, zi: np.ndarray,
                   position: np.ndarray, omega_dt: np.ndarray, rc: np.ndarray, rs: np.ndarray, order: np.ndarray,
                   seg_start: np.ndarray, seg_gain: np.ndarray, seg_coef: np.ndarray, mains: np.ndarray,
                   period: np.ndarray) -> None:
    """``out[j]`` (n, 6) <- the next ``n`` samples of row ``rows[j]``; positions advance."""
    for j in range(rows.size):
        r = rows[j]
        run_into(state[r], out[j], sos, zi[r], position[r], omega_dt[r], rc[r], rs[r], order[r], seg_start[r],
                 seg_gain[r], seg_coef[r], mains[r, :period[r]])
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
        self.position = np.zeros(n, np.int64)
        self.omega_dt = np.zeros(n)
        self.rot_re = np.zeros((n, ANCHOR))
        self.rot_im = np.zeros((n, ANCHOR))
        self.order = np.ones(n, np.int64)
        # levels (plant schedule) and mains tables, widened as rows with more need them
        self.seg_start = np.full((n, 1), NO_LEVEL, np.int64)
        self.seg_gain = np.zeros((n, 1, N_DISTURBANCES))
        self.seg_coef = np.zeros((n, 1, N_PERIODIC, N_DISTURBANCES))
        self.period = np.ones(n, np.int64)
        self.mains = np.zeros((n, 1, N_DISTURBANCES))
        self.current = np.zeros((n, 1, 4))

    def _widen(self, levels: int, period: int) -> None:
        """Make room for ``levels`` levels and a mains table of ``period`` samples."""
        n, width = self.state.shape[0], self.seg_start.shape[1]
        if levels > width:
            start = np.full((n, levels), NO_LEVEL, np.int64)
            gain, coef = np.zeros((n, levels, N_DISTURBANCES)), np.zeros((n, levels, N_PERIODIC, N_DISTURBANCES))
            start[:, :width], gain[:, :width], coef[:, :width] = self.seg_start, self.seg_gain, self.seg_coef
            self.seg_start, self.seg_gain, self.seg_coef = start, gain, coef
        if period > self.mains.shape[1]:
            mains, current = np.zeros((n, period, N_DISTURBANCES)), np.zeros((n, period, 4))
            mains[:, :self.mains.shape[1]], current[:, :self.current.shape[1]] = self.mains, self.current
            self.mains, self.current = mains, current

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
        levels, period = gen.seg_start.size, gen.mains.shape[0]
        self._widen(levels, period)
        self.state[row] = gen.pcg_state
        self.zi[row] = gen.zi[0]
        self.position[row] = gen.position
        self.omega_dt[row] = gen.omega / gen.fs
        self.rot_re[row], self.rot_im[row] = gen.rotation.real, gen.rotation.imag
        self.order[row] = gen.order
        self.seg_start[row] = NO_LEVEL
        self.seg_start[row, :levels], self.seg_gain[row, :levels] = gen.seg_start, gen.seg_gain
        self.seg_coef[row, :levels] = gen.seg_coef
        self.period[row] = period
        self.mains[row, :period], self.current[row, :period] = gen.mains, gen.current_table

    def generate_into(self, out: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Fill ``out`` (len(rows), n_samples, 6), float64, with the next ``n_samples`` of
        each row in ``rows`` (each from its own position); returns ``out``."""
        if self.sos is None:
            raise RuntimeError("DisturbanceBatch.generate_into before any load()")
        rows = np.ascontiguousarray(rows, dtype=np.int64)
        if out.ndim != 3 or out.shape[0] != rows.size or out.shape[2] != N_DISTURBANCES or out.dtype != np.float64:
            raise ValueError(f"DisturbanceBatch.generate_into: out must be float64 of shape ({rows.size}, n, 6)")
        _generate_rows(rows, out, self.state, self.sos, self.zi, self.position, self.omega_dt, self.rot_re,
                       self.rot_im, self.order, self.seg_start, self.seg_gain, self.seg_coef, self.mains,
                       self.period)
        return out

    def current_pickup(self, rows: np.ndarray, start: np.ndarray, n_samples: int) -> np.ndarray:
        """Mains pickup on the current measurement [A], (len(rows), n_samples, 4), of the
        samples ``start[j] ..`` of each row (as :meth:`DisturbanceGenerator.current_pickup`)."""
        rows = np.asarray(rows, dtype=np.int64)
        k = (np.asarray(start, np.int64)[:, None] + np.arange(int(n_samples))[None]) % self.period[rows][:, None]
        return self.current[rows[:, None], k]
