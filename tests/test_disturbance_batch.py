"""DisturbanceBatch: rows equal their own generators, at their own positions."""

import numpy as np
import pytest

from amb_env.model.rigs import OperatingPoint, rig
from amb_env.sim.disturbance_batch import DisturbanceBatch
from amb_env.sim.disturbances import DisturbanceConfig, DisturbanceGenerator

pytestmark = pytest.mark.numerics  # compares computation paths: tools/test.sh reruns it on a 2nd BLAS kernel


def _gen(speed, seed, cfg=None):
    return DisturbanceGenerator(rig("A"), OperatingPoint(speed, 18.0), cfg or DisturbanceConfig(), seed)


def test_rows_equal_their_generators_at_their_own_positions():
    gens = [_gen(2000.0, 1), _gen(2500.0, 2), _gen(3000.0, 3)]
    gens[1].generate(700)  # row 1 starts mid-anchor, not at 0
    batch = DisturbanceBatch(4)
    for r, g in enumerate(gens):
        batch.load(r, g)
    refs = [_gen(2000.0, 1), _gen(2500.0, 2), _gen(3000.0, 3)]
    refs[1].generate(700)
    for n, rows in ((500, [0, 1, 2]), (500, [2, 0]), (300, [1]), (500, [0, 1, 2])):
        out = batch.generate_into(np.empty((len(rows), n, 6)), np.array(rows))
        for j, r in enumerate(rows):
            # bitwise: both kernels inline one body (disturbances.run_into): the same IEEE
            # operations in the same order, no BLAS, numba without fastmath (no reordering, no FMA)
            assert np.array_equal(out[j], refs[r].generate(n))
    assert list(batch.position[:3]) == [g.position for g in refs]
    assert [g.position for g in gens] == [0, 700, 0]  # the loaded generators did not move


def test_load_and_generate_errors():
    batch = DisturbanceBatch(2)
    with pytest.raises(RuntimeError, match="before any load"):
        batch.generate_into(np.empty((1, 10, 6)), np.array([0]))
    batch.load(0, _gen(2500.0, 1))
    with pytest.raises(ValueError, match="low-pass differs"):
        batch.load(1, _gen(2500.0, 1, DisturbanceConfig(hydraulic_band_hz=300.0)))
    with pytest.raises(ValueError, match="shape"):
        batch.generate_into(np.empty((2, 10, 6)), np.array([0]))


def test_rows_with_fault_levels_and_mains_tables_equal_their_generators():
    """Rows carry their generator's plant-schedule levels and mains tables (the batch widens
    for a longer schedule and a longer mains period); bitwise, as above; the current pickup too."""
    sched = [(0, ("reference", 0.0)), (600, ("dry_run", 0.3)), (1100, ("wear", 1.0))]
    cfgs = [DisturbanceConfig(), DisturbanceConfig(mains_hz=60.0)]  # mains period 200, then 500 samples

    def gens():
        return [DisturbanceGenerator(rig("A"), OperatingPoint(2500.0, 18.0), cfgs[0], 5),
                DisturbanceGenerator(rig("A"), OperatingPoint(2500.0, 18.0), cfgs[1], 6, schedule=sched)]

    batch = DisturbanceBatch(2)
    for r, g in enumerate(gens()):
        batch.load(r, g)
    refs = gens()
    assert batch.seg_start.shape[1] == 3 and batch.mains.shape[1] == 500
    for k0 in range(0, 2000, 500):
        out = batch.generate_into(np.empty((2, 500, 6)), np.array([0, 1]))
        pickup = batch.current_pickup(np.array([0, 1]), np.array([k0, k0]), 500)
        for r in (0, 1):
            assert np.array_equal(out[r], refs[r].generate(500))
            assert np.array_equal(pickup[r], refs[r].current_pickup(500, k0))
    assert refs[1].seg_gain[1, 0] == pytest.approx(0.7 * refs[1].seg_gain[0, 0])  # dry run: fill 0.7
