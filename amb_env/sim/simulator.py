"""Block simulator for batches of discrete closed-loop modal models.

Every run follows :class:`~amb_env.model.modal.DiscreteModalModel`:
``xi[k+1] = lam * xi[k] + Bm u[k]``, ``y[k] = Re(Cm xi[k]) + D u[k]``. One call of
:meth:`BlockSimulator.step` advances all runs by one block (one environment step, usually
500 samples at ``dt = 1e-4`` s). The hot path per block is

1. input projection, one real BLAS call ``u @ [Re(Bm).T | Im(Bm).T]`` (split layout);
2. the diagonal recursion, sequential in time, in :func:`amb_env.sim._kernels.modal_scan_inplace`;
3. output projection ``[xi, u] @ [Re(Cm).T ; -Im(Cm).T ; D.T]``, one real BLAS call
   (the input projection copies ``u`` into the work buffer through an identity block).

Variants with fewer modes are *padded* to a common width (``lam = 0``, zero columns);
the kernel skips the padding. The projections of all runs are stacked products
(``np.matmul`` over per-run matrices), so runs of different variants share one call.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from amb_env.model.modal import DiscreteModalModel
from amb_env.sim._kernels import modal_scan_inplace

__all__ = ["BlockSimulator"]


class PendingSwitch(NamedTuple):
    """A variant switch scheduled inside a later block (see :meth:`BlockSimulator.set_model`)."""

    offset: int  # samples from the start of the next block [samples]
    run: int  # run index
    model: int  # index of the new variant
    shift: np.ndarray | None  # added to the mapped modal state, shape (n_modes of the new variant,)


def _check_variants(models: Sequence[DiscreteModalModel], same_phys: bool = True) -> None:
    """Raise ``ValueError`` unless all variants share signal layout, n_phys (``same_phys``) and ``dt``."""
    sigs = {(m.inputs, m.outputs, m.Bm.shape[1], m.Cm.shape[0], m.Vm.shape[0] if same_phys else 0) for m in models}
    dt0 = float(models[0].dt) if models else 0.0
    if len(sigs) != 1 or any(abs(float(m.dt) - dt0) > 1e-12 * abs(dt0) for m in models):
        raise ValueError("need >= 1 model; variants must share inputs, outputs, n_phys, dt")


class BlockSimulator:
    """Batch of independent runs of discrete modal closed loops, advanced block-wise.

    Parameters
    ----------
    models : sequence of DiscreteModalModel
        Plant variants (same inputs, outputs, ``dt`` and physical state set; the number
        of modes may differ).
    n_runs : int
        Number of independent runs.
    model_index : int or array_like of int, shape (n_runs,)
        Initial variant of every run.
    chunk_runs : int
        Runs advanced together through the projections and the scan; small chunks keep
        the work buffer (``chunk_runs`` x N x (2 n_modes + n_in) floats) in cache.
    outputs : array_like of int, optional
        Indices of the model outputs to compute (all by default); e.g. only the
        displacements when the currents are not used, which saves part of the output
        projection. ``step`` returns them in this order.
    n_modes : int, optional
        Pad to at least this many modes (fewer re-layouts when wider variants are added).
    cache_maps : bool
        Keep each pair's state map (:meth:`transition`) for the switches (default); off,
        a switch maps through the physical state (:meth:`map_state`).

    Notes
    -----
    Memory is ``O(n_runs * n_modes)`` for the state plus one block-sized work buffer; it
    does not grow with simulated time. All arithmetic is float64 and deterministic: a
    run's output does not depend on which other runs share the batch.
    """

    def __init__(
        self,
        models: Sequence[DiscreteModalModel],
        n_runs: int = 1,
        model_index: int | Sequence[int] | np.ndarray = 0,
        chunk_runs: int = 2,
        outputs: Sequence[int] | np.ndarray | None = None,
        n_modes: int | None = None,
        cache_maps: bool = True,
    ) -> None:
        _check_variants(models)
        self.models = tuple(models)
        self.n_runs = int(n_runs)
        self.chunk_runs = max(1, int(chunk_runs))
        self.n_in = models[0].Bm.shape[1]
        n_full = models[0].Cm.shape[0]
        self.outputs = np.arange(n_full) if outputs is None else np.asarray(outputs, dtype=np.int64)
        if self.outputs.ndim != 1 or np.any((self.outputs < 0) | (self.outputs >= n_full)):
            raise ValueError(f"outputs = {outputs!r}: must be indices in 0..{n_full - 1}")
        self.n_out = self.outputs.size
        self.dt = float(models[0].dt)
        self.cache_maps = bool(cache_maps)
        n = max(max(m.lam.size for m in models), int(n_modes or 0))
        self._allocate(n)
        self._maps: dict[tuple[int, int], np.ndarray] = {}
        self._maps_of: dict[int, set[tuple[int, int]]] = {}  # variant -> the cached maps from or to it
        self._x_re = np.zeros((self.n_runs, n))
        self._x_im = np.zeros((self.n_runs, n))
        self._model = np.zeros(self.n_runs, dtype=np.int64)
        self._lam_re = np.zeros((self.n_runs, n))  # per-run eigenvalues and active modes,
        self._lam_im = np.zeros((self.n_runs, n))  # rows kept in step with _model by _assign
        self._n_act = np.zeros(self.n_runs, dtype=np.int64)
        self._pending: list[PendingSwitch] = []
        self._work = np.empty(0)  # chunk work buffer, see _work_buffer
        self._assign(np.arange(self.n_runs), model_index)

    def _allocate(self, n: int) -> None:
        """Per-variant arrays of every variant in ``self.models``, padded to ``n`` modes."""
        self.n_modes, g_all = n, len(self.models)
        self._n = np.array([m.lam.size for m in self.models], dtype=np.int64)
        self._lam = np.zeros((g_all, n), dtype=complex)
        self._Bs = np.zeros((g_all, self.n_in, 2 * n + self.n_in))
        self._Bs[:, :, 2 * n :] = np.eye(self.n_in)
        self._Cs = np.zeros((g_all, 2 * n + self.n_in, self.n_out))
        for g, m in enumerate(self.models):
            self._fill(g, m)
        self._refresh()

    def _refresh(self) -> None:
        """Derived per-variant arrays, after a change of the variants."""
        self._lam_re_of, self._lam_im_of = self._lam.real.copy(), self._lam.imag.copy()
        self._stack_key = b""  # models of the runs behind the cached stacked matrices

    def _fill(self, g: int, m: DiscreteModalModel) -> None:
        """Write variant ``m`` into row ``g`` of the per-variant arrays (zero padding)."""
        n, k = self.n_modes, m.lam.size
        self._lam[g] = 0.0
        self._lam[g, :k] = m.lam
        self._Bs[g, :, : 2 * n] = 0.0
        self._Bs[g, :, :k] = m.Bm.T.real
        self._Bs[g, :, n : n + k] = m.Bm.T.imag
        full = np.zeros((2 * n + self.n_in, m.Cm.shape[0]))
        full[:k] = m.Cm.T.real
        full[n : n + k] = -m.Cm.T.imag
        full[2 * n :] = np.asarray(m.D, dtype=float).T
        self._Cs[g] = full[:, self.outputs]

    def add_models(self, models: Sequence[DiscreteModalModel],
                   slots: Sequence[int] | np.ndarray | None = None) -> np.ndarray:
        """Take more variants after construction; returns their indices.

        Parameters
        ----------
        models : sequence of DiscreteModalModel
            New variants, with the inputs, outputs and ``dt`` of the existing ones. Their
            physical state set may differ (a fleet unit with an extra dynamic element);
            :meth:`set_model` then maps only between variants of equal ``n_phys``.
        slots : array_like of int, optional
            Write the variants over these existing indices instead of appending (a bounded
            cache reusing the slots of variants no run uses any more). The caller makes
            sure no run is on, or has a pending switch to, such a slot.

        Returns
        -------
        ndarray of int
            Index of every new variant, for :meth:`reset` and :meth:`set_model`.

        Notes
        -----
        Existing variants and runs keep their arrays and results bit for bit, unless a new
        variant has more modes than the padded width (``n_modes``): then every array is
        widened, which changes later results by rounding only.
        """
        models = list(models)
        if not models:
            return np.zeros(0, dtype=np.int64)
        _check_variants([self.models[0], *models], same_phys=False)
        g0 = len(self.models)
        idx = np.arange(g0, g0 + len(models)) if slots is None else np.asarray(slots, dtype=np.int64)
        if idx.shape != (len(models),) or (slots is not None and (idx.min() < 0 or idx.max() >= g0)):
            raise ValueError(f"slots = {slots!r}: need one existing index (0..{g0 - 1}) per model")
        all_models = list(self.models)
        if slots is None:
            all_models += models  # at idx = g0, g0 + 1, ...
        else:
            for g, m in zip(idx.tolist(), models, strict=True):
                all_models[g] = m
        self.models = tuple(all_models)
        if slots is not None:  # transitions from or to an overwritten variant are stale
            for g in idx.tolist():
                self._forget_maps(g)
        n = max(self.n_modes, *(m.lam.size for m in models))
        if n > self.n_modes:
            self._relayout(n)
            return idx
        extra = len(self.models) - self._lam.shape[0]  # appended rows (the others are laid out)
        if extra:
            self._n = np.concatenate([self._n, np.zeros(extra, np.int64)])
            self._lam = np.concatenate([self._lam, np.zeros((extra, n), complex)])
            self._Bs = np.concatenate([self._Bs, np.zeros((extra, *self._Bs.shape[1:]))])
            self._Bs[-extra:, :, 2 * n :] = np.eye(self.n_in)
            self._Cs = np.concatenate([self._Cs, np.zeros((extra, *self._Cs.shape[1:]))])
        for g in idx.tolist():
            self._n[g] = self.models[g].lam.size
            self._fill(g, self.models[g])
        self._refresh_rows(idx)
        return idx

    def _refresh_rows(self, idx: np.ndarray) -> None:
        """:meth:`_refresh` for the variants ``idx`` only (written or appended): the other rows'
        derived arrays are kept, not copied again."""
        extra = self._lam.shape[0] - self._lam_re_of.shape[0]
        if extra:
            n = self.n_modes
            self._lam_re_of = np.concatenate([self._lam_re_of, np.zeros((extra, n))])
            self._lam_im_of = np.concatenate([self._lam_im_of, np.zeros((extra, n))])
        self._lam_re_of[idx], self._lam_im_of[idx] = self._lam[idx].real, self._lam[idx].imag
        self._stack_key = b""

    def _relayout(self, n: int) -> None:
        """Lay out every variant again, padded to ``n >= n_modes`` modes; the runs' state
        and eigenvalue rows are padded to match (values kept)."""
        old = self.n_modes
        self._allocate(n)
        for name in ("_x_re", "_x_im"):
            a = np.zeros((self.n_runs, n))
            a[:, :old] = getattr(self, name)
            setattr(self, name, a)
        self._lam_re = self._lam_re_of[self._model]
        self._lam_im = self._lam_im_of[self._model]
        self._work = np.empty(0)

    @property
    def state(self) -> np.ndarray:
        """Modal state, shape (n_runs, n_modes), complex128 (copy; padding is zero)."""
        return self._x_re + 1j * self._x_im

    @state.setter
    def state(self, value: np.ndarray) -> None:
        value = np.asarray(value, dtype=complex)
        if value.shape != (self.n_runs, self.n_modes):
            raise ValueError(f"state must have shape {(self.n_runs, self.n_modes)}")
        self._x_re[:] = value.real
        self._x_im[:] = value.imag
        self._clean(np.arange(self.n_runs))

    @property
    def model_index(self) -> np.ndarray:
        """Current variant of every run, shape (n_runs,) (copy)."""
        return self._model.copy()

    def models_of(self, runs: np.ndarray) -> np.ndarray:
        """Current variant of ``runs`` (a new array)."""
        return self._model[runs]

    def physical_state(self) -> np.ndarray:
        """Full-order physical state ``Re(Vm xi)`` of every run, shape (n_runs, n_phys)."""
        xi, ms = self.state, [self.models[g] for g in self._model]
        return np.array([(m.Vm @ xi[r, : m.lam.size]).real for r, m in enumerate(ms)])

    def reset(
        self,
        runs: Sequence[int] | np.ndarray | None = None,
        state: np.ndarray | None = None,
        model_index: int | Sequence[int] | np.ndarray | None = None,
    ) -> None:
        """Reset runs: set their variant (no state mapping) and their modal state.

        Parameters
        ----------
        runs : array_like of int, optional
            Runs to reset (all by default); their pending switches are dropped.
        state : ndarray, shape (len(runs), n_modes), complex, optional
            New modal state; zero by default.
        model_index : int or array_like of int, optional
            New variant for these runs; unchanged by default.
        """
        runs = np.arange(self.n_runs) if runs is None else np.asarray(runs, dtype=np.int64)
        dropped = set(runs.tolist())
        self._pending = [p for p in self._pending if p.run not in dropped]
        if model_index is not None:
            self._assign(runs, model_index)
        value = np.zeros((runs.size, self.n_modes), complex) if state is None else state
        value = np.broadcast_to(np.asarray(value, dtype=complex), (runs.size, self.n_modes))
        self._x_re[runs] = value.real
        self._x_im[runs] = value.imag
        self._clean(runs)

    def shift_state(self, runs: Sequence[int] | np.ndarray, delta: np.ndarray) -> None:
        """Add ``delta`` (complex, shape (n_modes of each run's variant,) or broadcastable)
        to the modal state of ``runs``, e.g. when the steady state a deviation refers to
        changes (:mod:`amb_env.sim.periodic`)."""
        runs = np.atleast_1d(np.asarray(runs, dtype=np.int64))
        delta = np.asarray(delta, dtype=complex)
        k = delta.shape[-1]
        self._x_re[runs, :k] += delta.real
        self._x_im[runs, :k] += delta.imag
        self._clean(runs)

    def set_model(
        self,
        run_indices: int | Sequence[int] | np.ndarray,
        model_index: int,
        offset: int = 0,
        shift: np.ndarray | None = None,
    ) -> None:
        """Switch runs to another variant, mapping their state through physical space.

        ``xi_new = Wm_new @ Re(Vm_old @ xi_old) + shift``: the physical state
        (displacements) stays continuous wherever the kept subspaces of the two variants
        agree. ``shift`` makes the switch affine, for a simulator of deviations from a
        steady state that changes with the variant (:mod:`amb_env.sim.periodic`).

        Parameters
        ----------
        run_indices : int or array_like of int
            Runs to switch.
        model_index : int
            Index of the new variant in ``models``.
        offset : int
            Sample offset [samples] into the next :meth:`step` call at which the switch
            happens: 0 switches now, ``0 < offset < N`` splits the next block, larger
            offsets are carried over to later blocks.
        shift : ndarray, shape (n_modes of the new variant,), complex, optional
            Added to the mapped state of every switched run.
        """
        runs = np.atleast_1d(np.asarray(run_indices, dtype=np.int64))
        if offset < 0:
            raise ValueError("offset must be >= 0")
        if offset == 0:
            self._switch(runs, int(model_index), shift)
        else:
            self._pending += [PendingSwitch(int(offset), int(r), int(model_index), shift) for r in runs]

    def _forget_maps(self, g: int) -> None:
        """Drop the cached maps from or to variant ``g`` (its slot is overwritten), from both
        variants' indices, so that no stale key piles up."""
        for k in self._maps_of.pop(g, ()):
            self._maps.pop(k, None)
            for other in k:
                if other != g and other in self._maps_of:
                    self._maps_of[other].discard(k)

    def transition(self, new: int, old: int) -> np.ndarray:
        """Cached map ``[Re xi_old ; Im xi_old] -> xi_new``, shape (n_new, 2 n_old)."""
        if (new, old) not in self._maps:
            v_old, w_new = self._phys_pair(new, old)
            self._maps[new, old] = w_new @ np.hstack([v_old.real, -v_old.imag])
            self._maps_of.setdefault(new, set()).add((new, old))
            self._maps_of.setdefault(old, set()).add((new, old))
        return self._maps[new, old]

    def _phys_pair(self, new: int, old: int) -> tuple[np.ndarray, np.ndarray]:
        """``Vm`` of ``old`` and ``Wm`` of ``new``; refuses variants of different physical state sets."""
        v_old, w_new = self.models[old].Vm, self.models[new].Wm
        if v_old.shape[0] != w_new.shape[1]:
            raise ValueError(f"variants {old} -> {new}: physical state sets differ ({v_old.shape[0]} vs "
                             f"{w_new.shape[1]} states); switch only between variants of one parameter set")
        return v_old, w_new

    def map_state(self, new: int, old: int, split: np.ndarray) -> np.ndarray:
        """``Wm_new @ Re(Vm_old @ xi_old)`` for ``split = [Re xi_old ; Im xi_old]``, shape
        (2 n_old,): the state of variant ``old`` mapped into variant ``new``.

        With ``cache_maps`` through the cached :meth:`transition` (one n_new x 2 n_old map
        per pair, worth it where pairs repeat: a fixed grid of variants); otherwise through
        the physical state, two products of n_phys x n (a fleet world meets most pairs once,
        and building the map costs n_old times more than using it). The two differ by
        rounding only.
        """
        if self.cache_maps:
            return self.transition(new, old) @ split
        v_old, w_new = self._phys_pair(new, old)
        n_old = v_old.shape[1]
        return w_new @ (v_old.real @ split[:n_old] - v_old.imag @ split[n_old:])

    def _switch(self, runs: np.ndarray, new: int, shift: np.ndarray | None = None) -> None:
        """Map the state of ``runs`` into variant ``new`` (plus ``shift``) and assign it.

        Run by run: switches come one or a few at a time (an onset, a ramp step).
        """
        n_new = self._n[new]
        for r in runs.tolist():
            old = int(self._model[r])
            n_old = self._n[old]
            split = np.concatenate((self._x_re[r, :n_old], self._x_im[r, :n_old]))
            if self.cache_maps:  # this product's form, not map_state's: the ideal world stays bit for bit
                xi_new = (split[None] @ self.transition(new, old).T)[0]
            else:
                xi_new = self.map_state(new, old, split)
            if shift is not None:
                xi_new = xi_new + shift
            self._x_re[r] = 0.0
            self._x_im[r] = 0.0
            self._x_re[r, :n_new] = xi_new.real
            self._x_im[r, :n_new] = xi_new.imag
        self._assign(runs, new)
        self._clean(runs)

    def _assign(self, runs: np.ndarray, model_index: int | Sequence[int] | np.ndarray) -> None:
        """Set the variant of ``runs`` without touching their state."""
        idx = np.broadcast_to(np.asarray(model_index, dtype=np.int64), runs.shape)
        if idx.size and (idx.min() < 0 or idx.max() >= len(self.models)):
            raise IndexError("model_index out of range")
        self._model[runs] = idx
        self._lam_re[runs] = self._lam_re_of[idx]
        self._lam_im[runs] = self._lam_im_of[idx]
        self._n_act[runs] = self._n[idx]

    def _clean(self, runs: np.ndarray) -> None:
        """Zero the padding and the imaginary part of real modes for ``runs``."""
        for r in runs:
            real_mode = self._lam_im[r] == 0.0
            self._x_im[r, real_mode] = 0.0
            self._x_re[r, self._n_act[r] :] = 0.0

    def step(self, u: np.ndarray, runs: Sequence[int] | np.ndarray | None = None) -> np.ndarray:
        """Advance every run (or only ``runs``) by one block.

        Parameters
        ----------
        u : ndarray, shape (n_runs, N, n_in) or (len(runs), N, n_in), float
            Inputs of the block, in the units of :data:`amb_env.channels.INPUTS`.
        runs : array_like of int, optional
            Advance only these runs (the others keep their state and pending switches);
            e.g. a vector environment resetting some of its episodes.

        Returns
        -------
        y : ndarray, shape (len(u), N, n_out), float64
            Outputs ``y[k] = Re(Cm xi[k]) + D u[k]`` for the same samples.
        """
        sel = np.arange(self.n_runs) if runs is None else np.asarray(runs, dtype=np.int64)
        u = np.ascontiguousarray(u, dtype=np.float64)
        if u.ndim != 3 or u.shape[0] != sel.size or u.shape[2] != self.n_in:
            raise ValueError(f"u must have shape ({sel.size}, N, {self.n_in})")
        n_samp = u.shape[1]
        if not self._pending:
            return self._advance_runs(u, None if runs is None else sel)
        mine = set(sel.tolist())
        # switches of this block, by sample and run (stable: scheduling order within a sample)
        due = sorted((p for p in self._pending if p.offset < n_samp and p.run in mine), key=lambda p: (p.offset, p.run))
        self._pending = [p._replace(offset=p.offset - n_samp) if p.run in mine else p for p in self._pending
                         if not (p.run in mine and p.offset < n_samp)]
        if not due:
            return self._advance_runs(u, None if runs is None else sel)
        # every run advances in one batched piece with the variant it starts with; each
        # switching run's state at its first switch is taken from the piece's state
        # trajectory, and the run is re-simulated from there, split at its switches
        switching = sorted({p.run for p in due})
        first = {r: min(p.offset for p in due if p.run == r) for r in switching}
        pos = {int(r): j for j, r in enumerate(sel)}
        capture = (np.array([pos[r] for r in switching]), np.array([first[r] for r in switching]))
        y, (cap_re, cap_im) = self._advance_runs(u, None if runs is None else sel, capture)
        for i, r in enumerate(switching):
            j, start = pos[r], first[r]
            self._x_re[r], self._x_im[r] = cap_re[i], cap_im[i]
            mine_due = [(p.offset, p.model, p.shift) for p in due if p.run == r]
            for cut in sorted({o for o, _, _ in mine_due} | {n_samp}):
                if cut > start:
                    y[j, start:cut] = self._advance_runs(np.ascontiguousarray(u[j : j + 1, start:cut]),
                                                         np.array([r]))[0]
                for o, g, shift in mine_due:
                    if o == cut:
                        self._switch(np.array([r]), g, shift)
                start = cut
        return y

    def _work_buffer(self, shape: tuple[int, int]) -> np.ndarray:
        """The work buffer of one chunk, shape (runs, N, 2 n_modes + n_in): a view of one
        array kept between calls (a fresh block-sized array per chunk costs page faults
        that are slow on a virtual machine, slower still with both cores busy)."""
        size = shape[0] * shape[1] * self._Bs.shape[2]
        if self._work.size < size:
            self._work = np.empty(size)
        return self._work[:size].reshape(*shape, self._Bs.shape[2])

    def _advance_runs(self, u: np.ndarray, runs: np.ndarray | None, capture: tuple | None = None):
        """Advance ``runs`` (all if ``None``) through ``u``: stacked products and the scan,
        ``chunk_runs`` runs at a time so that the work buffer stays in cache.

        Returns ``y``; with ``capture = (rows, samples)`` (rows of ``u``, sample indices)
        also ``(re, im)``, shape (len(rows), n_modes): the state of each such row at the
        start of its sample.

        ``np.matmul`` on the stacked per-run projection matrices runs one BLAS product per
        run with the same shapes whatever the batch, so a run's result does not depend on
        the other runs (bit for bit).
        """
        sel = slice(None) if runs is None else runs
        models = self._model[sel]
        key = models.tobytes()
        if self._stack_key != key:
            self._stack_key = key
            self._Bs_stack = self._Bs[models]
            self._Cs_stack = self._Cs[models]
        x_re, x_im = self._x_re[sel], self._x_im[sel]
        if runs is not None:
            x_re, x_im = np.ascontiguousarray(x_re), np.ascontiguousarray(x_im)
        lam_re, lam_im, n_act = self._lam_re[sel], self._lam_im[sel], self._n_act[sel]
        y = np.empty((u.shape[0], u.shape[1], self.n_out))
        n = self.n_modes
        todo: dict[int, list[int]] = {}  # chunk start -> captures in that chunk
        if capture is not None:
            rows, samples = capture
            cap_re, cap_im = np.zeros((rows.size, n)), np.zeros((rows.size, n))
            for i, row in enumerate(rows.tolist()):
                todo.setdefault(row - row % self.chunk_runs, []).append(i)
        for a in range(0, u.shape[0], self.chunk_runs):
            c = slice(a, a + self.chunk_runs)
            w = self._work_buffer(u[c].shape[:2])
            np.matmul(u[c], self._Bs_stack[c], out=w)
            modal_scan_inplace(w, lam_re[c], lam_im[c], n_act[c], x_re[c], x_im[c])
            for i in todo.get(a, ()):
                cap_re[i], cap_im[i] = w[rows[i] - a, samples[i], :n], w[rows[i] - a, samples[i], n : 2 * n]
            np.matmul(w, self._Cs_stack[c], out=y[c])
        if runs is not None:
            self._x_re[runs], self._x_im[runs] = x_re, x_im
        return y if capture is None else (y, (cap_re, cap_im))
