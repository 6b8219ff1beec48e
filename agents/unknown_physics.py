"""Is an out-of-menu fault observable at all? The transfer factors it moves, against the scatter (issue 20).

For one fleet unit at one operating point (2500 rpm, nominal flow, 20 degC) the environment
is run with every state at a few severities, the fault present from the first block:

* noise-free (``noise_scale=0``: no sensor noise, unbalance, hydraulic force or tones), the
  settled transfer factors of the last block: from the test signal to the measured
  displacement (``transfer_factor``, ``T_x``) and to the measured coil current
  (``current_factor``, ``T_i``), at the two transfer-factor lines on the four axes, their
  ratio ``T_x / T_i``, the displacement-to-current ratio (the plant as seen through the
  probes), and the coil impedance relative to the model's (``coil_impedance``, ``Z``: the
  current loop, which only the amplifier and the coil move);
* with the default disturbances, the block-to-block scatter of the same quantities on
  the unit's healthy episode (settled blocks, synchronous average of 4 blocks);
* noise-free, the unit-to-unit scatter of the healthy values over the training units (what
  a detector on the nominal model must tolerate, and what a unit's commissioning baseline
  removes).

Every move is the largest over the 8 (line, axis) entries of ``|z_fault / z_ref - 1|``,
given relative and in units of the scatter of that entry (the ``z`` scores of
:func:`observability`).

Why it matters, in one loop per axis (loop gain ``L = C g P A``, ``g`` the probe gain):
``T_x = g P A / (1 + L) = T / C`` and ``T_i = A / (1 + L)``. At 20 Hz ``|L| >> 1``, so
``T_x ~ 1 / C`` holds the same whatever ``g`` or the magnet constant: the displacement
features cannot see a drifting probe there. ``T_i ~ 1 / (C g P)`` and
``T_x / T_i = g P`` scale with ``g`` and with ``ki`` one to one.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.episodes import FAULT_STATES, EpisodeSpec, rollout
from amb_env.channels import COMPONENT_FAULTS
from amb_env.model.closed_loop import UnstableLoopError

FEATURES = ("transfer_factor", "current_factor", "coil_impedance")
#: The quantities compared: test -> displacement, test -> current, their ratio, and the coil
#: impedance relative to the model's (``coil_impedance``, :mod:`amb_env.envs.features`).
QUANTITIES = ("T_x", "T_i", "T_x/T_i", "Z", "Z_y/Z_x")


def _env_kwargs(rig: str, unit_id: int, noise: float, blocks: int) -> dict[str, Any]:
    return {"rig": rig, "unit": int(unit_id), "episode_blocks": blocks, "noise_scale": float(noise),
            "features": ("multi_model", *FEATURES), "flow_range_rel": (1.0, 1.0),
            "temperature_range_c": (20.0, 20.0), "unknown_menu": COMPONENT_FAULTS, "p_incipient": 0.0}


def _complex(rec: dict[str, np.ndarray], key: str) -> np.ndarray:
    v = np.asarray(rec[f"obs/{key}"], float)
    h = v.shape[-1] // 2
    return v[..., :h] + 1j * v[..., h:]


def quantities(rec: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``T_x``, ``T_i``, ``T_x / T_i`` and ``Z`` (T, 8) complex of one record (``tf_format="re_im"``), and
    ``Z_y / Z_x`` (T, 4) per bearing plane and line (a unit's scatter moves the axes of a plane alike;
    the two ``Z`` entries only when the record has ``coil_impedance``);
    ``T_x`` is relative to the bank's reference magnitude (a fixed scale, it cancels in every ratio)."""
    tx, ti = _complex(rec, "transfer_factor"), _complex(rec, "current_factor")
    out = {"T_x": tx, "T_i": ti, "T_x/T_i": tx / ti}
    if "obs/coil_impedance" in rec:
        z = _complex(rec, "coil_impedance")  # entry 4 f + a, axes x1, y1, x2, y2
        out.update({"Z": z, "Z_y/Z_x": z[..., 1::2] / z[..., 0::2]})
    return out


def _run(rig: str, unit_id: int, state: str, severity: float, noise: float, blocks: int,
         seed: int) -> dict[str, np.ndarray]:
    opts: dict[str, Any] = {"fault": state, "speed_rpm": 2500.0}
    if state != "reference":
        opts.update(severity=float(severity), onset_s=0.0, ramp_s=0.0)
    rec = rollout(EpisodeSpec(0, seed, opts, _env_kwargs(rig, unit_id, noise, blocks)))
    return quantities({k: np.asarray(v) for k, v in rec.items()})


def observability(rig: str = "A", unit_id: int = 1, severities: tuple[float, ...] = (0.2, 0.5, 1.0),
                  fleet_units: tuple[int, ...] = (1, 2, 3, 4, 6, 7, 8, 9), blocks: int = 30,
                  seed: int = 7, states: tuple[str, ...] | None = None) -> dict[str, Any]:
    """The table of the module docstring; ``states``: the fault states moved (default every one).

    Returns
    -------
    dict
        ``moves``: ``{state: {severity: {quantity: {"rel": max |z/z_ref - 1|, "z_noise": max
        |z - z_ref| / block sd, "z_fleet": max |z - z_ref| / unit-to-unit sd}}}}``;
        ``noise_sd_rel`` / ``fleet_sd_rel``: the median relative scatter per quantity.
    """
    ref = {q: v[-1] for q, v in _run(rig, unit_id, "reference", 0.0, 0.0, blocks, seed).items()}
    noisy = _run(rig, unit_id, "reference", 0.0, 1.0, blocks, seed)
    settled = slice(8, None)  # after the 4-block average has filled twice
    noise_sd = {q: np.std(v[settled].real, axis=0) + 1j * np.std(v[settled].imag, axis=0)
                for q, v in noisy.items()}
    units = [{q: v[-1] for q, v in _run(rig, u, "reference", 0.0, 0.0, blocks, seed).items()} for u in fleet_units]
    fleet_sd = {q: np.std([u[q].real for u in units], axis=0) + 1j * np.std([u[q].imag for u in units], axis=0)
                for q in QUANTITIES}

    def z(d: np.ndarray, sd: np.ndarray) -> float:
        return float(np.max(np.hypot(d.real / sd.real, d.imag / sd.imag)))

    moves: dict[str, Any] = {}
    every = (*FAULT_STATES[1:], *COMPONENT_FAULTS)
    for state in every if states is None else states:
        if state not in every:
            raise ValueError(f"states: {state!r} is not a fault state; allowed values are {every}")
        moves[state] = {}
        for s in severities:
            try:
                last = {q: v[-1] for q, v in _run(rig, unit_id, state, s, 0.0, blocks, seed).items()}
            except UnstableLoopError as e:  # a degraded amplifier on some rig B units: the machine trips
                moves[state][f"{s:g}"] = {"unstable": str(e)[:200]}
                continue
            moves[state][f"{s:g}"] = {q: {"rel": float(np.max(np.abs(last[q] / ref[q] - 1))),
                                          "z_noise": z(last[q] - ref[q], noise_sd[q]),
                                          "z_fleet": z(last[q] - ref[q], fleet_sd[q])} for q in QUANTITIES}
    med = {name: {q: float(np.median(np.abs(sd[q]) / np.abs(ref[q]))) for q in QUANTITIES}
           for name, sd in (("noise_sd_rel", noise_sd), ("fleet_sd_rel", fleet_sd))}
    return {"rig": rig, "unit": unit_id, "moves": moves, **med}
