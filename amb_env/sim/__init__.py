"""Simulation of a closed-loop model: test signals, disturbances, scenarios, block simulator.

* :mod:`~amb_env.sim.signals`: the multisine / PRBS test signals;
* :mod:`~amb_env.sim.disturbances` (one run), :mod:`~amb_env.sim.disturbance_batch` (many runs)
  and :mod:`~amb_env.sim._pcg64` (numpy's PCG64 stream inside numba): unbalance, hydraulic
  force, sensor noise and runout;
* :mod:`~amb_env.sim.scenario`: what happens when (fault onsets and ramps, speed);
* :mod:`~amb_env.sim.simulator` and :mod:`~amb_env.sim._kernels`: the batched modal block
  simulator; :mod:`~amb_env.sim.periodic`: the test signal's periodic steady state;
* :mod:`~amb_env.sim.rig_simulator`: all of it together, producing
  :class:`~amb_env.records.MeasurementRecord` blocks.
"""
