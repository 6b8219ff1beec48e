"""Feature pipeline on rig records: identified model bank and Goertzel transfer factors.

:class:`FeatureExtractor` is fitted once per rig and then computes the paper's two
feature sets per block, on the environment's feature path
(:class:`detectors.synchronous.SynchronousBank`, synchronous average of ``n_avg``
blocks of the block-periodic multisine test signal):

* ``multi_model``: ``log`` std of the balanced residual of one identified model per
  state and axis (paper Fig. 8/9);
* ``transfer_factor``: Goertzel transfer factors at the two significant frequencies.

Fitting (:meth:`FeatureExtractor.fit`) uses what a rig records:

1. **Models** (:mod:`detectors.identification`): one identification experiment per state,
   independent broadband noise on all four axes, identified by SIPCA with validated
   order and ``B``, ``D`` by least squares on the full-rate record.
2. **Balancing filter** (:func:`detectors.balancing.design_noise_balancing_filter`)
   from the block-to-block noise of the monitoring records, after removing the speed
   harmonics as the bank does (``PipelineConfig.noise_records``): the residual noise is
   equally strong in every band (the identification's output-error weighting stays the
   model-based :func:`detectors.balancing.design_balancing_filter`).
3. **Significant frequencies** (:func:`detectors.significant.select_frequencies`) from
   the transfer factors of monitoring records at the excited tones away from the speed
   harmonics.
4. **Classifiers** (:func:`detectors.classify.fit_classifier`) on the features of
   monitoring records of several seeds (random unbalance phase and noise); the
   multi-model one on the residual power per model
   (:meth:`FeatureExtractor.mm_classifier_features`).

Generic code on records: the simulated training records of the environment come from
:mod:`amb_env.envs.extractor` (:func:`~amb_env.envs.extractor.build_default_extractor`).
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from detectors.balancing import BalancingFilter
from detectors.bin_weights import BinWeights, bank_balancing
from detectors.classify import ClassifierConfig, ConfidenceClassifier, fit_classifier
from detectors.defaults import BLOCK, FS_HZ
from detectors.identification import identify_experiment
from detectors.multimodel import residual_power
from detectors.significant import select_frequencies
from detectors.statespace import DiscreteStateSpace
from detectors.training import (
    STATES,
    candidate_tones,
    features_by_state,
    synchronous_features,
    tf_features,
)

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PipelineConfig:
    """Settings of :class:`FeatureExtractor` (part of the cache key).

    Parameters
    ----------
    fs : float
        Sample rate [Hz].
    block : int
        Block length [samples]; equals the test-signal period.
    decimate, horizon : int
        SIPCA decimation factor and past = future horizon at the decimated rate.
    orders : tuple of int
        Candidate model orders (validated on the second half of the decimated record
        if several; no single order suits all states of rig A).
    n_avg : int
        Blocks in the synchronous average of the classifier features.
    n_significant : int
        Number of significant Goertzel frequencies.
    level : float
        Classifier confidence level. 0.9999: the held-out blocks that the 0.99 regions
        miss are "unknown", not confused (docs/paper_reproduction.md); wider regions
        remove them while the well separated classes stay disjoint.
    band : (float, float)
        Balancing band [Hz].
    speed_rpm : float
        Speed of the training records [rpm].
    mm_features : {"power", "log"}
        Input of the multi-model classifier, computed from :meth:`FeatureExtractor.
        block_features`: ``"power"`` the balanced residual power per model, summed over
        the axes (:func:`detectors.multimodel.residual_power`, 4 features; default, see
        there why), ``"log"`` the ``log`` std per model and axis as they are (16).
    balancing : {"bins", "noise", "model"}
        Design of the bank's balancing filter: ``"bins"`` one weight per test bin and
        axis that whitens the noise of the bank's own estimate exactly
        (:func:`detectors.bin_weights.design_bank_noise_weights`), ``"noise"`` an IIR
        filter that whitens the smoothed residual noise of the monitoring records
        (:func:`detectors.balancing.design_noise_balancing_filter`), ``"model"``
        flattens the identified reference model's response
        (:func:`detectors.balancing.design_balancing_filter`, the identification's
        weighting filter).
    noise_records : {"harmonic_free", "raw"}
        Records the ``"noise"`` design whitens: ``"harmonic_free"`` (default) the
        monitoring records minus their speed harmonics
        (:func:`detectors.synchronous.remove_speed_harmonics`), i.e. the residual noise
        the bank sees after its own harmonic least squares (the consistent design), or
        ``"raw"`` (leakage of the speed harmonics included). Measured accuracies of
        both: ``docs/benchmarks.md``.
    harmonics : tuple of int
        Speed orders fitted and removed by least squares (1x, 2x, 3x and, for a pump,
        the blade-pass order ``z``; :mod:`detectors.harmonics`).
    lines_hz : tuple of float
        Lines at fixed frequencies removed with them [Hz] (e.g. the mains pickup at
        50 Hz and its harmonics): fitted where off the block grid; on-grid ones (e.g.
        100, 200, 300 Hz on the 20 Hz grid) are dropped from the residual bins and from
        the candidate transfer-factor tones.
    guard_hz : float
        Half width of the band around 1x, 2x, 3x whose test bins the bank and the
        candidate transfer-factor tones leave out [Hz] (0: only the least squares'
        variance-inflation criterion, :class:`detectors.synchronous.SynchronousBank`).
    """

    fs: float = FS_HZ
    block: int = BLOCK
    decimate: int = 4
    horizon: int = 30
    orders: tuple[int, ...] = (40, 48)
    n_avg: int = 4
    n_significant: int = 2
    level: float = 0.9999
    band: tuple[float, float] = (20.0, 1000.0)
    speed_rpm: float = 2500.0
    mm_features: str = "power"
    balancing: str = "noise"
    noise_records: str = "harmonic_free"
    harmonics: tuple[int, ...] = (1, 2, 3)
    lines_hz: tuple[float, ...] = ()
    guard_hz: float = 25.0

    def key(self) -> str:
        """Stable JSON of the settings."""
        return json.dumps(dataclasses.asdict(self), sort_keys=True)


class FeatureExtractor:
    """Fitted feature pipeline (config + models, filter, frequencies, classifiers).

    Attributes
    ----------
    config : PipelineConfig
    models : dict str → DiscreteStateSpace
        Identified model per state, at ``fs`` (``frequency_response(f) -> (n_f, 4, 4)``).
    balancing : BalancingFilter or BinWeights
    u_period : ndarray, shape (block, 4)
        One period of the monitoring multisine [A].
    freqs : tuple of float
        Significant Goertzel frequencies [Hz].
    mm_classifier, tf_classifier : ConfidenceClassifier or None
        Trained at ``config.n_avg`` on :meth:`mm_classifier_features` and on the
        transfer factors of :meth:`block_features`.
    """

    def __init__(self, config: PipelineConfig, models: Mapping[str, DiscreteStateSpace],
                 balancing: BalancingFilter | BinWeights | None, u_period: FloatArray, freqs: Sequence[float],
                 mm_classifier: ConfidenceClassifier | None = None,
                 tf_classifier: ConfidenceClassifier | None = None) -> None:
        self.config, self.models, self.balancing = config, dict(models), balancing
        self.u_period = np.asarray(u_period, float)
        self.freqs = tuple(float(f) for f in freqs)
        self.mm_classifier, self.tf_classifier = mm_classifier, tf_classifier
        Href = self.models[next(iter(self.models))].frequency_response(np.array(self.freqs))
        self.tf_scale = np.abs(np.diagonal(Href[:, :4, :4], axis1=1, axis2=2))  # (n_freq, 4)

    @property
    def states(self) -> tuple[str, ...]:
        """State names, in bank order."""
        return tuple(self.models)

    def block_features(self, u: FloatArray | None, y: FloatArray, n_avg: int | None = None,
                       speed_rpm: float | None = None, balancing: object = "default",
                       skip: int = 4) -> tuple[FloatArray, FloatArray]:
        """Both feature sets per block of one monitoring record (SynchronousBank path).

        Parameters
        ----------
        u : ndarray or None
            Test signal [A] (unused: the record must be block aligned with
            :attr:`u_period`; kept for the measured-record interface).
        y : ndarray, shape (n_blocks·block, 4)
            Displacement [m].
        n_avg : int, optional
            Default ``config.n_avg``.
        speed_rpm : float, optional
            Default ``config.speed_rpm``.
        balancing : BalancingFilter, BinWeights or None, optional
            Override of the balancing filter (``None``: no filter).
        skip : int
            Leading blocks dropped.

        Returns
        -------
        mm : ndarray, shape (n, 4 n_models)
            ``log`` balanced residual std [log m].
        tf : ndarray, shape (n, 8 n_significant)
            ``[Re, Im]`` of the transfer factors over the reference model's ``|H_aa|``.
        """
        c = self.config
        W = self.balancing if isinstance(balancing, str) else balancing
        mm, T = synchronous_features(list(self.models.values()), W, self.u_period, self.freqs,
                                     np.asarray(y, float), n_avg or c.n_avg,
                                     speed_rpm or c.speed_rpm, skip, lines=(c.harmonics, c.lines_hz),
                                     guard_hz=c.guard_hz)
        return mm, tf_features(T, self.tf_scale)

    def mm_classifier_features(self, mm: FloatArray) -> FloatArray:
        """Input of :attr:`mm_classifier` from the ``mm`` output of :meth:`block_features`.

        Parameters
        ----------
        mm : ndarray, shape (n, 4 n_models)
            ``log`` balanced residual std per model and axis [log m].

        Returns
        -------
        ndarray
            ``(n, n_models)`` residual power [µm²] (``config.mm_features == "power"``) or
            ``mm`` itself (``"log"``).
        """
        kind = self.config.mm_features
        if kind == "power":
            return residual_power(mm, len(self.models))
        if kind == "log":
            return np.atleast_2d(np.asarray(mm, float))
        raise ValueError(f"PipelineConfig.mm_features must be 'power' or 'log', got {kind!r}")

    def classify(self, mm: FloatArray, tf: FloatArray) -> tuple[list[str], list[str]]:
        """Both classifiers on the outputs of :meth:`block_features`.

        Returns
        -------
        mm_labels, tf_labels : list of str
            State names, ``"unknown"`` or ``"ambiguous"``, per block.

        Raises
        ------
        ValueError
            ``mm_classifier`` or ``tf_classifier`` is None (not fitted).
        """
        if self.mm_classifier is None or self.tf_classifier is None:
            raise ValueError("FeatureExtractor.classify: mm_classifier or tf_classifier is None; "
                             "fit them with FeatureExtractor.fit or load a file that holds both")
        return (self.mm_classifier.predict(self.mm_classifier_features(mm)),
                self.tf_classifier.predict(tf))

    @classmethod
    def fit(cls, identification: Mapping[str, tuple[FloatArray, FloatArray]],
            monitoring: Mapping[str, list[tuple[FloatArray, FloatArray]]],
            config: PipelineConfig | None = None,
            models: Mapping[str, DiscreteStateSpace] | None = None) -> FeatureExtractor:
        """Fit from identification and monitoring records (see module docstring).

        Parameters
        ----------
        identification : mapping state → (u (N, 4) [A], y (N, 4) [m])
            Broadband identification records; the first state is the reference.
        monitoring : mapping state → list of (u, y)
            Block-aligned multisine monitoring records (several seeds).
        config : PipelineConfig, optional
        models : mapping state → DiscreteStateSpace, optional
            Already identified models (then ``identification`` is not used).
        """
        c = PipelineConfig() if config is None else config
        W = None
        if models is None:  # reference first: its weighting filter is the bank's
            models = {}
            for s, (u, y) in identification.items():
                models[s], info = identify_experiment(
                    u, y, c.fs, c.speed_rpm, decimate=c.decimate, horizon=c.horizon,
                    orders=c.orders, band=c.band, balancing=W, harmonics=c.harmonics, lines_hz=c.lines_hz)
                W = info["balancing"] if W is None else W
        models = dict(models)
        u_period = next(iter(monitoring.values()))[0][0][: c.block]
        W = bank_balancing(c, models, W, monitoring, u_period)
        cand = candidate_tones(u_period, c.speed_rpm, c.fs, guard_hz=c.guard_hz, exclude_hz=c.lines_hz)
        _, T = features_by_state(list(models.values()), W, u_period, cand, monitoring, c.n_avg,
                                 c.speed_rpm, lines=(c.harmonics, c.lines_hz), guard_hz=c.guard_hz)
        sig = select_frequencies(T, cand, k=c.n_significant)
        ex = cls(c, models, W, u_period, sig.freqs)
        ccfg = ClassifierConfig(level=c.level)
        mm, tf = {}, {}
        for s, records in monitoring.items():
            f = [ex.block_features(u, y) for u, y in records]
            mm[s] = np.concatenate([a for a, _ in f])
            tf[s] = np.concatenate([b for _, b in f])
        ex.mm_classifier = fit_classifier(
            {s: ex.mm_classifier_features(v) for s, v in mm.items()}, ccfg)
        ex.tf_classifier = fit_classifier(tf, ccfg)
        return ex

    # ---------------------------------------------------------------- persistence
    def save(self, path: str | os.PathLike) -> None:
        """Write to ``path`` (.npz; config and names as JSON inside).

        Raises
        ------
        ValueError
            ``balancing`` is None: the file format holds the balancing filter.
        """
        if self.balancing is None:
            raise ValueError("FeatureExtractor.save: balancing is None, but the file stores the "
                             "balancing filter (W_b, W_a); build the extractor with a BalancingFilter")
        arrs: dict[str, np.ndarray] = {"u_period": self.u_period, "freqs": np.array(self.freqs)}
        if isinstance(self.balancing, BinWeights):
            arrs.update(W_f=self.balancing.f, W_w=self.balancing.w)
        else:
            arrs.update(W_b=self.balancing.b, W_a=self.balancing.a)
        for i, m in enumerate(self.models.values()):
            for k in "ABCD":
                arrs[f"m{i}_{k}"] = getattr(m, k)
        for tag, clf in (("mm", self.mm_classifier), ("tf", self.tf_classifier)):
            if clf is not None:
                for k in ("means", "inv_covs", "stds", "threshold"):
                    arrs[f"{tag}_{k}"] = getattr(clf, k)
        meta = {"config": dataclasses.asdict(self.config), "states": list(self.models),
                "classifier_config": dataclasses.asdict(ClassifierConfig(level=self.config.level))}
        _atomic_npz(Path(path), meta=np.array(json.dumps(meta)), **arrs)

    @classmethod
    def load(cls, path: str | os.PathLike) -> FeatureExtractor:
        """Read a file written by :meth:`save`."""
        with np.load(path) as z:
            meta = json.loads(str(z["meta"]))
            # files from before these fields: log features, model-based filter
            c = {"mm_features": "log", "balancing": "model", "noise_records": "raw", **meta["config"]}
            cfg = PipelineConfig(**{**c, "band": tuple(c["band"]), "orders": tuple(c["orders"]),
                                    "harmonics": tuple(c.get("harmonics", (1, 2, 3))),
                                    "lines_hz": tuple(c.get("lines_hz", ())),
                                    "guard_hz": float(c.get("guard_hz", 25.0))})
            models = {s: DiscreteStateSpace(z[f"m{i}_A"], z[f"m{i}_B"], z[f"m{i}_C"], z[f"m{i}_D"], 1 / cfg.fs)
                      for i, s in enumerate(meta["states"])}
            ccfg = ClassifierConfig(**meta["classifier_config"])
            clf = {}
            for tag in ("mm", "tf"):
                if f"{tag}_means" in z:
                    clf[tag] = ConfidenceClassifier(tuple(meta["states"]), z[f"{tag}_means"], z[f"{tag}_inv_covs"],
                                                    z[f"{tag}_stds"], z[f"{tag}_threshold"], ccfg)
            W = (BinWeights(z["W_f"], z["W_w"], cfg.fs) if "W_f" in z
                 else BalancingFilter(z["W_b"], z["W_a"], cfg.fs))
            return cls(cfg, models, W, z["u_period"], z["freqs"], clf.get("mm"), clf.get("tf"))


def _atomic_npz(path: Path, **arrays: np.ndarray) -> None:
    """``np.savez`` to exactly ``path``, atomically (temporary sibling, fsync, rename).

    Written through an open handle, so numpy appends no ``.npz`` to a name in another case
    or without extension; an existing file survives any failure untouched. (``detectors``
    does not import ``amb_env``, hence this small copy of :func:`amb_env._io.atomic_write`.)
    """
    import tempfile

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, allow_pickle=False, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def relevant_modes(modes: Sequence[Mapping[str, float]], band: tuple[float, float] = (20.0, 1000.0),
                   max_damping: float = 0.3) -> list[float]:
    """Natural frequencies [Hz] of the lightly damped modes inside ``band``."""
    lo, hi = band
    return [m["f_hz"] for m in modes if lo <= m["f_hz"] <= hi and m["damping"] < max_damping]


__all__ = ["STATES", "FeatureExtractor", "PipelineConfig", "relevant_modes"]
