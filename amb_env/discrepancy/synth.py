"""Synthetic measurement records from a parameter set (tests and blind studies)."""

from __future__ import annotations

import numpy as np

from amb_env.channels import IDX_NOISE, IDX_TEST
from amb_env.model.build import build_model
from amb_env.model.rigs import RigParams
from amb_env.records import MeasurementRecord
from amb_env.sim.signals import make_test_signal
from amb_env.sim.simulator import BlockSimulator


def synth_record(params: RigParams, seconds: float = 20.0, seed: int = 0,
                 noise_rms_m: float | None = None, amplitude_a: float = 0.25,
                 speed_rpm: float | None = None, block: int = 500, signal: str = "multisine",
                 flow_m3h: float | None = None, temperature_c: float | None = None) -> MeasurementRecord:
    """Simulate a record: random-phase multisine on all four axes plus white sensor noise.

    Parameters
    ----------
    params : RigParams
        Truth plant.
    seconds : float
        Duration [s] at ``fs = 1e4`` Hz.
    seed : int
        Seed of test-signal phases and noise.
    noise_rms_m : float, optional
        Sensor noise RMS [m]; ``params.sensor.noise_rms`` by default.
    amplitude_a : float
        Multisine peak amplitude per axis [A].
    speed_rpm : float, optional
        Shaft speed [rpm]; nominal by default.
    block : int
        Multisine period [samples].
    signal : str
        ``"multisine"`` (the same lines on all axes) or ``"zippered"`` (disjoint lines per
        axis, the identification signal).
    flow_m3h, temperature_c : float, optional
        Operating point [m^3/h], [degC]; the rig's nominal flow and the reference temperature by default.
    """
    speed = params.nominal.speed_rpm if speed_rpm is None else speed_rpm
    model = build_model(params, speed_rpm=speed, flow_m3h=flow_m3h, temperature_c=temperature_c,
                        use_disk_cache=False)
    n = int(round(seconds * 1e4)) // block * block
    rng = np.random.default_rng(seed)
    u = np.zeros((1, n, 10))
    u[0, :, IDX_TEST] = make_test_signal(signal, amplitude_a, seed=seed,
                                         block=block).generate(n)
    sd = params.sensor.noise_rms if noise_rms_m is None else noise_rms_m
    u[0, :, IDX_NOISE] = rng.normal(0.0, sd, (n, 4))
    sim = BlockSimulator([model], 1)
    y = np.concatenate([sim.step(u[:, i:i + block]) for i in range(0, n, block)], axis=1)[0]
    return MeasurementRecord(fs=1e4, test_signal=u[0, :, IDX_TEST], displacement=y[:, :4],
                             current=y[:, 4:], speed_rpm=float(speed))
