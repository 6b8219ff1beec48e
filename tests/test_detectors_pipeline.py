"""Feature pipeline on the real rig model (detectors.pipeline, identification, training)."""

from __future__ import annotations

import numpy as np
import pytest

from amb_env.envs.extractor import (
    known_modes,
    simulate_identification,
    simulate_monitoring,
    simulate_states,
)
from amb_env.model.build import build_model
from amb_env.model.rigs import rig
from amb_env.records import MeasurementRecord, read_record, write_record
from amb_env.sim.disturbances import DisturbanceConfig
from detectors.identification import (
    BroadbandNoise,
    identify_experiment,
    modal_regressors,
    n4sid_identify,
    remove_harmonics,
    weighted_modal_regressors,
)
from detectors.pipeline import FeatureExtractor, PipelineConfig

TONES = np.arange(20.0, 1001.0, 20.0)
NO_TONES = DisturbanceConfig(blade_pass=False, mains=False)


@pytest.fixture(scope="module")
def fitted():
    r = rig("A")
    # the identification's accuracy is tested without the tonal lines: with the blade pass and
    # the mains pickup on, the SIPCA H-inf FRF error of rig A's reference grows from 0.045 to
    # 0.11 whether or not the lines are removed first (removing even one extra sinusoid, 208 Hz,
    # raises it to 0.22 on the tones-free record): an open point of issue 17 (report of 17b)
    ident = simulate_identification(r, states=("reference", "loose_nut"), disturbances=NO_TONES)
    mon = simulate_monitoring(r, states=("reference", "loose_nut"), n_blocks=20,
                              seeds=tuple(range(12)), disturbances=NO_TONES)
    return FeatureExtractor.fit(ident, mon, PipelineConfig(orders=(40,))), r


def test_broadband_noise_is_independent_per_axis():
    u = BroadbandNoise(n=20_000, seed=3).generate(20_000)
    np.testing.assert_allclose(u.std(axis=0), 0.25, rtol=1e-9)
    c = np.corrcoef(u.T)
    assert np.max(np.abs(c - np.eye(4))) < 0.05


def test_weighted_regressors_equal_filtered_regressors():
    """Input-side weighting = filtering every full-rate regressor column per output."""
    from scipy import signal

    from detectors.balancing import BalancingFilter

    rng = np.random.default_rng(0)
    A = np.zeros((5, 5))
    A[:2, :2] = [[0.9, 0.3], [-0.3, 0.9]]
    A[2, 2] = 0.5
    A[3:, 3:] = [[0.2, -0.6], [0.6, 0.2]]
    Q = rng.standard_normal((5, 5))
    A = Q @ A @ np.linalg.inv(Q)
    C, u = rng.standard_normal((4, 5)), rng.standard_normal((3000, 4))
    ba = [signal.butter(3, 0.1 + 0.05 * i) for i in range(4)]
    W = BalancingFilter(np.array([b for b, _ in ba]), np.array([a for _, a in ba]), 1e4)
    M = modal_regressors(A, C, u).reshape(3000, 4, -1)
    for o, (b, a) in enumerate(ba):
        M[:, o] = signal.lfilter(b, a, M[:, o], axis=0)
    ref = M[100::3].reshape(-1, M.shape[2])
    np.testing.assert_allclose(weighted_modal_regressors(A, C, u, W, 100, 3), ref,
                               atol=1e-12 * np.abs(ref).max())


def test_remove_harmonics_kills_the_speed_lines():
    t = np.arange(20_000) / 1e4
    rng = np.random.default_rng(0)
    x = rng.standard_normal((20_000, 1)) * 0.1
    y = x + 3 * np.cos(2 * np.pi * 41.6667 * t + 0.3)[:, None]
    np.testing.assert_allclose(remove_harmonics(y, 41.6667, 1e4), x - x.mean(), atol=0.02)


def test_identified_frf_close_to_true_model(fitted):
    ex, r = fitted
    for s, m in ex.models.items():
        Ht = build_model(r, s, 1.0).frequency_response(TONES)[:, :4, :4]
        e = np.linalg.norm(m.frequency_response(TONES) - Ht, 2, axis=(1, 2))
        assert np.median(e / np.linalg.norm(Ht, 2, axis=(1, 2))) < 0.06, s


def test_sipca_cross_checked_against_n4sid(fitted):
    """Independent N4SID (nfoursid) on the same record: poles and FRFs agree.

    Fast variant: the first 4000 decimated samples (1.6 s at 2.5 kHz), 20 block rows.
    """
    ex, r = fitted
    u, y = simulate_identification(r, states=("reference",), disturbances=NO_TONES)["reference"]
    m4 = n4sid_identify(u, y, 1e4, 2500.0, 40, block_rows=20, n_samples=4000)
    f4, _ = m4.poles_hz()
    fi, _ = ex.models["reference"].poles_hz()
    for ft in known_modes(r, ("reference",))["reference"]:
        a, b = f4[np.argmin(np.abs(f4 - ft))], fi[np.argmin(np.abs(fi - ft))]
        assert abs(a - b) / ft < 0.005, (ft, a, b)
        assert abs(a - ft) / ft < 0.01 and abs(b - ft) / ft < 0.01, (ft, a, b)
    fe = np.linspace(20, 1000, 491)
    Ht = build_model(r, "reference", 1.0).frequency_response(fe)[:, :4, :4]
    nt = np.linalg.norm(Ht, 2, axis=(1, 2)).max()
    for m, tol in ((m4, 0.15), (ex.models["reference"], 0.08)):
        assert np.linalg.norm(m.frequency_response(fe) - Ht, 2, axis=(1, 2)).max() / nt < tol


def test_identification_noise_free_is_accurate():
    from amb_env.sim.disturbances import DisturbanceConfig

    r = rig("A")
    u, y = simulate_identification(r, states=("reference",), duration_s=2.0,
                                   disturbances=DisturbanceConfig.none())["reference"]
    m, info = identify_experiment(u, y, 1e4, 2500.0, orders=(40,))
    Ht = build_model(r, "reference", 1.0).frequency_response(TONES)[:, :4, :4]
    e = np.linalg.norm(m.frequency_response(TONES) - Ht, 2, axis=(1, 2))
    assert np.median(e / np.linalg.norm(Ht, 2, axis=(1, 2))) < 0.03
    assert info["order"] == 40


def test_classifiers_separate_reference_and_loose_nut(fitted):
    ex, r = fitted
    test = simulate_monitoring(r, states=("reference", "loose_nut"), n_blocks=20, seeds=(7,), disturbances=NO_TONES)
    hit = hit_mm = tot = 0
    for s, ((u, y),) in test.items():
        mm, tf = ex.block_features(u, y)
        p_mm, p_tf = ex.classify(mm, tf)
        hit += sum(p == s for p in p_tf)
        hit_mm += sum(p == s for p in p_mm)
        tot += len(tf)
    assert hit / tot >= 0.9
    assert hit_mm / tot >= 0.9
    assert ex.mm_classifier.means.shape == (2, 2)  # residual power of 2 models


def test_save_load_roundtrip(fitted, tmp_path):
    ex, r = fitted
    ex.save(tmp_path / "ex.npz")
    ex2 = FeatureExtractor.load(tmp_path / "ex.npz")
    u, y = simulate_states(r, states=("loose_nut",), n_blocks=10, seed=5)["loose_nut"]
    a, b = ex.block_features(u, y), ex2.block_features(u, y)
    np.testing.assert_allclose(a[0], b[0], rtol=1e-9)
    np.testing.assert_allclose(a[1], b[1], rtol=1e-9)
    assert ex2.config.mm_features == "power"
    assert ex.classify(*a) == ex2.classify(*b)


def test_runs_unchanged_on_mat_record(fitted, tmp_path):
    ex, r = fitted
    u, y = simulate_states(r, states=("loose_nut",), n_blocks=12, seed=7)["loose_nut"]
    rec = MeasurementRecord(fs=1e4, test_signal=u, displacement=y,
                            current=np.zeros_like(y), speed_rpm=2500.0)
    back = read_record(write_record(tmp_path / "rec.mat", rec))
    a = ex.block_features(u, y)
    b = ex.block_features(np.asarray(back.test_signal), np.asarray(back.displacement))
    np.testing.assert_allclose(a[1], b[1], rtol=1e-9)


def _small_extractor(balancing=None, classifiers=False) -> FeatureExtractor:
    """A FeatureExtractor of two 2-state models, built without any simulation."""
    from detectors.classify import ClassifierConfig, fit_classifier
    from detectors.statespace import DiscreteStateSpace

    def model(p: float) -> DiscreteStateSpace:
        return DiscreteStateSpace(np.diag([p, -p]), np.ones((2, 4)), np.ones((4, 2)), np.zeros((4, 4)), 1e-4)

    rng = np.random.default_rng(0)
    clf = {}
    if classifiers:
        feats = {s: rng.normal(k, 0.1, (40, 3)) for k, s in enumerate(("reference", "loose_nut"))}
        ccfg = ClassifierConfig(level=PipelineConfig().level)  # as save() stores it
        clf = {"mm_classifier": fit_classifier(feats, ccfg), "tf_classifier": fit_classifier(feats, ccfg)}
    return FeatureExtractor(PipelineConfig(), {"reference": model(0.5), "loose_nut": model(0.6)}, balancing,
                            rng.normal(size=(500, 4)), (540.0,), **clf)


def test_classify_without_classifiers_names_the_fix():
    with pytest.raises(ValueError, match="mm_classifier or tf_classifier is None"):
        _small_extractor().classify(np.zeros((1, 8)), np.zeros((1, 8)))


def test_save_without_balancing_filter_names_the_field(tmp_path):
    with pytest.raises(ValueError, match="balancing is None"):
        _small_extractor().save(tmp_path / "ex.npz")
    assert not (tmp_path / "ex.npz").exists()


def test_save_load_roundtrip_keeps_models_and_classifiers(tmp_path):
    from detectors.balancing import BalancingFilter

    W = BalancingFilter(np.tile([1.0, 0.3], (4, 1)), np.tile([1.0, -0.5], (4, 1)), 10_000.0)
    ex = _small_extractor(W, classifiers=True)
    ex.save(tmp_path / "ex.npz")
    ex2 = FeatureExtractor.load(tmp_path / "ex.npz")
    assert ex2.states == ex.states and ex2.freqs == ex.freqs
    for s in ex.states:
        for k in "ABCD":
            np.testing.assert_array_equal(getattr(ex2.models[s], k), getattr(ex.models[s], k))
    np.testing.assert_array_equal(ex2.balancing.b, W.b)
    for tag in ("mm_classifier", "tf_classifier"):
        c, c2 = getattr(ex, tag), getattr(ex2, tag)
        for k in ("means", "inv_covs", "stds", "threshold"):
            np.testing.assert_array_equal(getattr(c2, k), getattr(c, k))
        assert c2.classes == c.classes and c2.cfg == c.cfg
