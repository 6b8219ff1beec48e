"""PumpBatch._truth (a numba kernel) against the vectorised numpy formula it replaced."""

import types

import numpy as np
import pytest

from amb_env.envs.core import PumpBatch

pytestmark = pytest.mark.numerics  # a numba kernel against a numpy formula: tools/test.sh reruns it

#: fields the kernel computes in floating point (the others are copies or integers: bitwise)
COMPUTED = ("severity", "time_since_onset_s")


def _numpy_truth(events, speed, world, sel, t_end):
    ev = events[sel]
    has = ev[:, 0] > 0
    after = has & (t_end >= ev[:, 2])
    ramped = ev[:, 3] > 0
    frac = np.where(ramped, np.clip((t_end - ev[:, 2]) / np.where(ramped, ev[:, 3], 1.0), 0.0, 1.0), 1.0)
    return dict(state=np.where(after, ev[:, 0], 0).astype(np.int64),
                severity=np.where(after, ev[:, 1] * frac, 0.0),
                fault_severity=np.where(has, ev[:, 1], 0.0), onset_s=np.where(has, ev[:, 2], -1.0),
                time_since_onset_s=np.where(after, t_end - ev[:, 2], -1.0), speed_rpm=speed[sel].copy(),
                episode_fault=ev[:, 0].astype(np.int64), time_s=t_end.copy(),
                unit_id=world[sel, 0].astype(np.int64), flow_m3h=world[sel, 1], temperature_c=world[sel, 2])


def test_truth_kernel_equals_the_numpy_formula():
    rng = np.random.default_rng(0)
    n = 4000
    ev = np.zeros((n, 4))
    ev[:, 0] = rng.integers(0, 4, n)
    faulty = ev[:, 0] > 0
    ev[:, 1] = rng.choice(np.arange(0.2, 1.01, 0.1), n) * faulty
    ev[:, 2] = rng.uniform(0.25, 1.5, n) * faulty
    ev[:, 3] = np.where(rng.random(n) < 0.3, rng.uniform(0.5, 3.0, n), 0.0) * faulty
    world = np.column_stack([rng.integers(0, 40, n), rng.choice([9.0, 18.0, 23.4], n), rng.choice([10.0, 60.0], n)])
    batch = types.SimpleNamespace(_events=ev, _speed=rng.choice([2000.0, 2500.0, 3000.0], n), _world=world)
    sel = rng.permutation(n)[: n // 2]
    t = (rng.integers(1, 61, sel.size) * 500 - 1) / 1e4
    t[:40] = ev[sel[:40], 2]  # exactly at the onset: the fault counts
    got, want = PumpBatch._truth(batch, sel, t), _numpy_truth(ev, batch._speed, world, sel, t)
    assert sorted(got) == sorted(want)
    for k in want:
        assert got[k].dtype == want[k].dtype, k
        if k in COMPUTED:
            # rtol=1e-15 (~5 ulp): (t - onset) / ramp * severity, three IEEE operations in both;
            # measured 0, a compiler that fused them into an FMA would differ by <= 2 ulp
            np.testing.assert_allclose(got[k], want[k], rtol=1e-15, atol=0, err_msg=k)
        else:
            assert np.array_equal(got[k], want[k]), k
    partial = (got["severity"] > 0) & (got["severity"] < got["fault_severity"])
    assert partial.sum() > 10  # the sample holds ramps in progress
