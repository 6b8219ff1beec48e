"""The ``calibrated_twin`` strategy: calibration workflow -> twin -> bank and classifiers on the twin.

Commissioning a unit (:meth:`CalibratedTwin.commission`):

1. the unit's identification record (:func:`identification_record`): 20 s of healthy
   operation at :data:`~agents.transfer.worlds.COMMISSION_POINT` (2500 rpm, nominal flow,
   20 degC) with the zippered identification multisine (each line on one axis,
   0.25 A per axis), the default disturbances (unbalance, hydraulic force, sensor noise,
   runout), simulated exactly as ``scripts/make_measurement.py`` does;
2. the calibration workflow on it (:func:`amb_env.discrepancy.workflow.run_workflow`,
   against the rig's nominal model, the flow and water temperature given as known, every
   catalog effect a naming candidate): tolerance parameters calibrated, effects named,
   ``twin.json`` written; then every row the record did not identify (``identifiable``
   false) whose estimate left the unit's physical band (``prior_band``: the tolerance
   table's range at scale 1) is put back at its nominal value (:func:`hold_unidentified`,
   ``twin_identified.json``). Such a move is the calibration absorbing a discrepancy it
   cannot explain (seal clearance 0.2 -> 0.67 mm on a unit with a hidden eddy-current lag,
   whose wear episodes then left the pump model's range), not something the record shows.
   Rows inside their band are kept even when not identifiable one by one: together they
   carry the combinations the record does determine (holding every non-identifiable row
   at nominal raised unit 5's twin gap from 1.00 to 11.4, nominal 257; seed 4242 record);
3. the bank built on the twin (env kwarg ``model=twin.json``) and every detector of
   :data:`~agents.transfer.strategies.PLANT_DETECTORS` trained on episodes simulated on the
   twin (``unit=twin.json``, training seeds), exactly as the oracle does on the truth.

Nothing of the unit but that one record is used; the twin's training episodes are
simulations. The named effects and the calibration's gaps travel in
:attr:`~agents.transfer.strategies.DetectorSet.info`.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from agents.episodes import get_env
from agents.transfer.worlds import COMMISSION_POINT, TRAIN_WORLD, TransferContext
from amb_env._io import atomic_write_text

#: Duration of the identification record [s].
IDENTIFICATION_S = 20.0
#: Test signal of the identification record (``scripts/make_measurement.py --test-signal``).
IDENTIFICATION_SIGNAL = "zippered"


def identification_record(unit_path: str | Path, seed: int):
    """The unit's healthy identification record (module docstring, step 1).

    Parameters
    ----------
    unit_path : path
        Unit JSON (:meth:`amb_env.model.fleet.Unit.save`).
    seed : int
        Disturbance and test-signal seed.

    Returns
    -------
    amb_env.records.MeasurementRecord
    """
    from amb_env.model.fleet import load_unit
    from amb_env.sim.disturbances import DisturbanceConfig
    from amb_env.sim.rig_simulator import simulate_record
    from amb_env.sim.scenario import Scenario
    from amb_env.sim.signals import make_test_signal

    params = load_unit(unit_path).params
    p = COMMISSION_POINT
    scenario = Scenario((), speed_rpm=p["speed_rpm"], flow_m3h=p["flow_rel"] * params.nominal.flow_m3h)
    signal = make_test_signal(IDENTIFICATION_SIGNAL, seed=seed % 1000)
    rec, _ = simulate_record(params, scenario, IDENTIFICATION_S, signal, seed=seed,
                             disturbances=DisturbanceConfig(), progress=False)
    return rec


def hold_unidentified(twin_path: str | Path) -> tuple[Path, list[str]]:
    """Copy of a twin with every non-identifiable row outside its physical band put back at nominal.

    Parameters
    ----------
    twin_path : path
        ``twin.json`` of the calibration workflow (:mod:`amb_env.model.twin`).

    Returns
    -------
    path : Path
        ``twin_identified.json`` next to it (written atomically; ``load_twin`` checks it).
    held : list of str
        The rows put back at nominal: ``identifiable`` false and the estimate outside
        ``prior_band`` (module docstring, step 2).
    """
    from amb_env.model.twin import load_twin, save_twin

    twin_path = Path(twin_path)
    doc = load_twin(twin_path).doc
    values, held = dict(doc["values"]), []
    for row in doc["calibrated"]:
        name, band = row["parameter"], row.get("prior_band")
        if name in values and not row["identifiable"] and band and not band[0] <= values[name] <= band[1]:
            values[name] = float(row["nominal"])
            held.append(name)
    src = dict(doc["source"], held_at_nominal=held)
    out = save_twin(twin_path.with_name("twin_identified.json"), doc["rig"], doc["nominal_without"], values,
                    doc["calibrated"], doc["effects"], doc["operating_point"], src, doc["arrays"])
    load_twin(out)  # refuses (TwinFileError naming the key) a value the components reject
    return out, held


#: Tolerance rows (:mod:`amb_env.model.tolerances`) that are the parameter of a catalog effect the
#: rigs' nominal models already contain (rig A: a first-order amplifier, a housing mode and a
#: one-sample delay). Hidden in a unit, such an effect changes a calibrated row rather than adding
#: a new element, so the workflow has nothing to name: the row itself is the finding.
EFFECT_ROWS: dict[str, str] = {"amplifier.bandwidth_hz": "amplifier_bandwidth", "housing.f0_hz": "housing_mode",
                               "housing.damping": "housing_mode", "housing.modal_mass": "housing_mode",
                               "controller.delay_samples": "computation_delay"}


def outside_band(twin_path: str | Path) -> list[dict[str, Any]]:
    """The twin's calibrated rows whose whole 95 % interval lies outside the unit's physical band.

    Parameters
    ----------
    twin_path : path
        A twin file (:mod:`amb_env.model.twin`).

    Returns
    -------
    list of dict
        ``parameter``, ``nominal``, ``estimate``, ``ci95``, ``prior_band`` and ``effect``: the
        catalog effect the row is the parameter of (:data:`EFFECT_ROWS`), or ``None``. A row that
        left its manufacturing band with its interval is a discrepancy of that kind; only
        identifiable rows qualify (the others are put back at nominal, :func:`hold_unidentified`).
    """
    from amb_env.model.twin import load_twin

    out = []
    for row in load_twin(twin_path).doc["calibrated"]:
        band, ci = row.get("prior_band"), row.get("ci95")
        if row["identifiable"] and band and ci and (ci[0] > band[1] or ci[1] < band[0]):
            out.append({k: row[k] for k in ("parameter", "nominal", "estimate", "ci95", "prior_band")}
                       | {"effect": EFFECT_ROWS.get(row["parameter"])})
    return out


def found_effects(cal: dict[str, Any]) -> list[str]:
    """Catalog effects a calibration points to: the workflow's named effects, then the effects of
    the rows that left their band (:func:`outside_band`), each once."""
    rows = [r["effect"] for r in cal.get("outside_band", []) if r["effect"]]
    return list(dict.fromkeys([*cal.get("named_effects", []), *rows]))


def record_key(record) -> str:
    """SHA-1 of a record's signals (test signal, displacement, current, speed): what a saved
    calibration is tied to."""
    h = hashlib.sha1()
    for a in (record.test_signal, record.displacement, record.current, record.speed_rpm):
        h.update(np.ascontiguousarray(np.asarray(a, np.float64)).tobytes())
    return h.hexdigest()


def calibrate_unit(record, rig_name: str, out_dir: Path) -> dict[str, Any]:
    """Run the calibration workflow on ``record``; the twin goes to ``out_dir/twin.json``.

    The summary is saved as ``out_dir/calibration.json`` with :func:`record_key`; a later call on
    the same record reuses it (an interrupted benchmark resumes without calibrating again), its
    twin read from ``out_dir`` (so a copied or moved output folder is reused, not its original).

    Returns
    -------
    dict
        ``twin`` (path of :func:`hold_unidentified`'s copy), ``held_at_nominal`` (rows put back
        at nominal), ``named_effects`` (names), ``gap_before``, ``gap_after_calibration``,
        ``gap_after``, ``unexplained``, ``calibration_s`` (wall time [s]), ``outside_band``
        (:func:`outside_band`) and ``found_effects`` (:func:`found_effects`).

    Raises
    ------
    RuntimeError
        The workflow wrote no twin (nothing was calibrated).
    """
    from amb_env.discrepancy.workflow import run_workflow
    from amb_env.model.effects import EFFECTS

    key, saved = record_key(record), Path(out_dir) / "calibration.json"
    if saved.exists():
        try:
            doc = json.loads(saved.read_text())
            doc["twin"] = str(saved.parent / Path(doc["twin"]).name)  # next to it, wherever the folder went
            if doc.get("record_sha1") == key and "held_at_nominal" in doc and Path(doc["twin"]).exists():
                return _with_findings({k: v for k, v in doc.items() if k != "record_sha1"})
        except (OSError, ValueError, KeyError, TypeError):
            pass  # damaged: calibrate again
    p = COMMISSION_POINT
    t0 = time.perf_counter()
    res = run_workflow(record, rig_name, [], out_dir=out_dir, candidates=list(EFFECTS),
                       temperature_c=p["temperature_c"])
    if not res.get("twin_model"):
        raise RuntimeError(f"calibration of {out_dir}: the workflow wrote no twin (calibrated rows: "
                           f"{len(res.get('calibrated') or [])}); check the identification record")
    twin, held = hold_unidentified(res["twin_model"])
    out = {"twin": str(twin), "held_at_nominal": held, "named_effects": [e["name"] for e in res["named_effects"]],
           "gap_before": float(res["gap_before"]), "gap_after_calibration": res["gap_after_calibration"],
           "gap_after": float(res["gap_after"]), "unexplained": bool(res["unexplained"]),
           "calibration_s": time.perf_counter() - t0}
    atomic_write_text(saved, json.dumps({**out, "record_sha1": key}, indent=1, default=float) + "\n")
    return _with_findings(out)


def _with_findings(cal: dict[str, Any]) -> dict[str, Any]:
    """``cal`` with ``outside_band`` and ``found_effects`` (derived from the twin file, so a saved
    calibration of an earlier version gets them too)."""
    cal = {**cal, "outside_band": outside_band(cal["twin"])}
    return {**cal, "found_effects": found_effects(cal)}


def twin_env(ctx: TransferContext, twin: str) -> dict[str, Any]:
    """Environment kwargs of the twin's training episodes (plant and bank on the twin, step 3);
    the bank is built here once (then read from the disk cache)."""
    kw = ctx.env(TRAIN_WORLD, twin, twin)
    get_env(kw)
    return kw
