"""End-to-end discrepancy workflow: estimate, locate, name (forward BIC), add, show."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from amb_env._io import atomic_write_text
from amb_env.discrepancy import locate
from amb_env.discrepancy.fit import (
    DELTA_BIC_MIN,
    EffectFit,
    Evaluator,
    joint_refit,
    refine_effect,
    screen_effect,
)
from amb_env.discrepancy.frf import estimate, tonal_lines
from amb_env.discrepancy.locate import consistent
from amb_env.model.effects import EFFECTS, without_effects
from amb_env.model.rigs import RIGS, RigParams, rig
from amb_env.records import MeasurementRecord, check_plausible

FORMAT = "amb-fault-gym/augmented-model"
N_REFINE = 3  # effects refined by least squares after the coarse screen


def _select(ev: Evaluator, base: RigParams, z0: np.ndarray, max_effects: int,
            candidates: list[str]) -> list[tuple[EffectFit, float]]:
    """Forward selection by BIC; from the second step on, each of the best screened
    candidates is re-fitted jointly with the effects already named (:func:`joint_refit`)
    and the step is judged on the joint fit's BIC."""
    chosen: list[tuple[EffectFit, float]] = []
    cur_params, cur_z, cur_bic = base, z0, ev.bic(z0, 0)
    while len(chosen) < max_effects and not consistent(cur_z):
        names = [n for n in candidates if n not in {c.effect.name for c, _ in chosen}]
        if not names:
            break
        screens = sorted((screen_effect(ev, EFFECTS[n], cur_params, cur_z) for n in names),
                         key=lambda s: s.cost)
        fits = [refine_effect(ev, s, cur_params, 2 if len(s.starts[0]) > 1 else 1)
                if s.starts else refine_effect(ev, s, cur_params)
                for s in screens[:N_REFINE]]
        prev = [c for c, _ in chosen]
        if prev:  # the earlier effects were fitted without the new one: re-fit jointly
            joint = min((joint_refit(ev, base, [*prev, f]) for f in fits),
                        key=lambda js: js[-1].bic)
        else:
            joint = [min(fits, key=lambda f: f.bic)]
        gain = cur_bic - joint[-1].bic + 0.0
        if gain <= DELTA_BIC_MIN:
            break
        chosen = [(f, g) for f, (_, g) in zip(joint, [*chosen, (None, gain)], strict=True)]
        cur_params, cur_z, cur_bic = joint[-1].params, joint[-1].z, joint[-1].bic
    return chosen


def _op_input(given: float | None, rec: MeasurementRecord, key: str) -> float | None:
    """A known operating input: given, else from the record's metadata, else unknown."""
    if given is not None:
        return float(given)
    v = rec.metadata.get(key) if isinstance(rec.metadata, dict) else None
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) else None


def run_workflow(rec: MeasurementRecord, rig_name: str, nominal_without: Sequence[str] = (),
                 out_dir: str | Path | None = None, max_effects: int = 2,
                 candidates: list[str] | None = None, *, resample: bool = False,
                 source: str | Path | None = None, flow_m3h: float | None = None,
                 temperature_c: float | None = None, calibrate: bool = True) -> dict:
    """Run the workflow on a record against the nominal model of ``rig_name``.

    The record is first checked against the rig
    (:func:`amb_env.records.plausibility.check_plausible`: sample rate, test signal on
    the 20 Hz grid of the 500-sample blocks, amplitudes within the air gap and the bias
    current), so that a record of another rig or in the wrong units is refused before
    any effect is fitted. Then the unit's tolerance parameters are calibrated
    (:mod:`.calibrate`) and effects named only where the data need them beyond the
    calibration (:mod:`.naming`).

    Parameters
    ----------
    rec : MeasurementRecord
        Measured record (test signal, displacement, current).
    rig_name : str
        ``"A"`` or ``"B"``.
    nominal_without : list of str
        Effects switched off in the nominal model.
    out_dir : path, optional
        Where the twin, the augmented model and the report go (nothing written if None).
    max_effects : int
        Forward-selection depth.
    candidates : list of str, optional
        Effects tried (all registered effects by default).
    resample : bool
        Resample a record at another sample rate to the rig's (else it is refused).
    source : path, optional
        Record file, named in errors and in the twin.
    flow_m3h, temperature_c : float, optional
        Known flow [m^3/h] and water temperature [degC]; by default the record's metadata
        (``flow_m3h``, ``temperature_c``) if it has them, else calibrated parameters.
    calibrate : bool
        ``False``: the uncalibrated workflow of issue 6 (forward BIC on the nominal).

    Returns
    -------
    dict
        Keys disagreement, named_effects, unexplained, gap_before,
        gap_after_calibration, gap_after, gap_reduction, calibrated, identified_combinations,
        operating_point, augmented_model, twin_model, residual_shape, frequencies_hz,
        observation, resampled_from_hz, and (private) ``_arrays``.

    Raises
    ------
    RecordError
        The record is implausible for the rig (names field, value and fix).
    ExcitationError
        The test signal cannot identify the responses.
    """
    if out_dir is not None:
        from amb_env.discrepancy.report import check_output_dir

        check_output_dir(out_dir)  # before the computation, not after it
    base = without_effects(rig(rig_name), list(nominal_without))
    plausible = check_plausible(rec, base, source=source, resample=resample)
    rec = plausible.record
    speed = float(np.mean(rec.speed_rpm))
    obs = estimate(rec, lines_hz=tonal_lines(base.blade_count, speed, rec.fs))
    q, temp = _op_input(flow_m3h, rec, "flow_m3h"), _op_input(temperature_c, rec, "temperature_c")
    ev = Evaluator(obs, speed, base, flow_m3h=q, temperature_c=temp)
    h0 = ev.h_test(base)
    z0 = locate.zscores(obs, obs.predict(h0))
    cands = {n: EFFECTS[n] for n in (candidates or EFFECTS)}
    result = (_calibrated(ev, base, z0, cands, max_effects, q, temp) if calibrate
              else _uncalibrated(ev, base, z0, cands, max_effects))
    z1, h1 = result["_arrays"]["z1"], result["_arrays"]["h1"]
    g0, g1 = locate.gap(z0), locate.gap(z1)
    result.update({
        "disagreement": locate.bands(obs, z0), "unexplained": not consistent(z1),
        "gap_before": g0, "gap_after": g1, "gap_reduction": 1.0 - g1 / g0 if g0 > 0 else 0.0,
        "remaining_disagreement": locate.bands(obs, z1),
        "residual_shape": locate.residual_shape(obs, z1, obs.predict(h1)),
        "augmented_model": None, "twin_model": None, "n_model_evaluations": ev.n_evals,
        "frequencies_hz": [float(f) for f in obs.f_hz], "resampled_from_hz": plausible.resampled_from_hz,
        "observation": {"mode": obs.mode, "n_bins": int(obs.f_hz.size), "n_channels": int(obs.value.shape[1]),
                        "identification_signal": _zippered(obs)}})
    result["_arrays"].update({"obs": obs, "z0": z0, "h0": h0})
    if out_dir is not None:
        _write_set(Path(out_dir), result, rig_name, nominal_without, speed, source)
    return result


def _zippered(obs) -> bool:
    """Every excited bin carries exactly one axis (the identification multisine)."""
    return bool(np.all(np.sum(np.abs(obs.u) > 1e-9 * np.abs(obs.u).max(), axis=1) == 1))


def _uncalibrated(ev: Evaluator, base: RigParams, z0: np.ndarray, cands: dict, max_effects: int) -> dict:
    chosen = _select(ev, base, z0, max_effects, list(cands))
    named = [{"name": f.effect.name, "parameters": f.values, "ci95": f.ci95, "delta_bic": float(d)}
             for f, d in chosen]
    z1 = chosen[-1][0].z if chosen else z0
    h1 = ev.h_test(chosen[-1][0].params) if chosen else ev.h_test(base)
    return {"named_effects": named, "calibrated": [], "gap_after_calibration": None,
            "identified_combinations": [], "operating_point": {"speed_rpm": ev.speed_rpm},
            "_arrays": {"z1": z1, "h1": h1, "hc": None, "zc": None,
                        "named_params": chosen[-1][0].params if chosen else base}}


def _calibrated(ev: Evaluator, base: RigParams, z0: np.ndarray, cands: dict, max_effects: int,
                q: float | None, temp: float | None) -> dict:
    from amb_env.discrepancy.calibrate import calibrate
    from amb_env.discrepancy.calreport import combinations, report_rows
    from amb_env.discrepancy.naming import _apply, name_effects

    cal = calibrate(ev, base, q, temp)
    params, flow, t_c = cal.problem.model(cal.t)
    hc, g_cal = ev.h_test(params, flow_m3h=flow, temperature_c=t_c), locate.gap(cal.z)
    st = name_effects(ev, cal, cands, max_effects)
    cal.t, cal.cov = st.t, (st.cov_t if st.cov_t is not None else cal.cov)
    params, flow, t_c = cal.problem.model(st.t)
    params = _apply(st.named, [n.values for n in st.named])(params)
    h1 = ev.h_test(params, flow_m3h=flow, temperature_c=t_c)
    named = [{"name": n.effect.name, "parameters": n.values, "ci95": n.ci95, "delta_bic": n.delta_bic,
              "share_of_gap": n.share} for n in st.named]
    op = {"speed_rpm": ev.speed_rpm, "flow_m3h": flow, "temperature_c": t_c,
          "flow_known": q is not None, "temperature_known": temp is not None}
    return {"named_effects": named, "calibrated": report_rows(cal), "gap_after_calibration": g_cal,
            "identified_combinations": combinations(cal), "operating_point": op,
            "_arrays": {"z1": st.z, "h1": h1, "hc": hc, "zc": cal.z, "named_params": params, "calibration": cal}}


def _write_set(out: Path, result: dict, rig_name: str, nominal_without: Sequence[str], speed: float,
               source: str | Path | None) -> None:
    """Twin, augmented model, report and plots into ``out``, swapped in as one set.

    Built in a temporary sibling (:func:`amb_env._io.atomic_directory`): a failure
    anywhere leaves the previous set (model, report and plots together) intact.
    """
    from amb_env._io import atomic_directory
    from amb_env.discrepancy.report import check_output_dir, write_report

    check_output_dir(out)  # again: it may have changed during the computation
    named = result["named_effects"]
    with atomic_directory(out) as tmp:
        save_augmented(tmp / "augmented_model.json", rig_name, list(nominal_without), named, speed)
        result["augmented_model"] = str(out / "augmented_model.json")
        if result["calibrated"]:
            from amb_env.discrepancy.twinfile import write_twin

            result["twin_model"] = str(out / "twin.json")
            write_twin(tmp, result, rig_name, nominal_without, source)
        write_report(tmp, result)


def save_augmented(path: str | Path, rig_name: str, nominal_without: list[str],
                   named: list[dict], speed_rpm: float | None = None) -> Path:
    """Write the augmented model (rig + removed + added effects) as JSON, atomically."""
    doc = {"format": FORMAT, "version": 1, "rig": rig_name,
           "nominal_without": list(nominal_without),
           "effects": [{"name": e["name"], "parameters": e["parameters"]} for e in named],
           "speed_rpm": speed_rpm}
    return atomic_write_text(path, json.dumps(doc, indent=2, allow_nan=False) + "\n")


class ModelFileError(ValueError):
    """An augmented model file (``model=FILE``) is malformed; names the file, key and fix."""

    def __init__(self, path: object, key: str, found: object, fix: str) -> None:
        self.path, self.key = str(path), key
        super().__init__(f"{path}: key {key!r}: found {found}; {fix}")


_MODEL_KEYS = ("format", "version", "rig", "nominal_without", "effects", "speed_rpm")
_MODEL_FIX = "expected the augmented_model.json written by scripts/discrepancy.py --out DIR"


def _is_speed(value: object) -> bool:
    if value is None:
        return True
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value) and value >= 0


def _read_model_doc(path: Path) -> dict:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ModelFileError(path, "(file)", f"an unreadable file ({exc})", _MODEL_FIX) from exc
    if not isinstance(doc, dict):
        raise ModelFileError(path, "(top level)", f"a JSON {type(doc).__name__}",
                             f"expected a JSON object with keys {_MODEL_KEYS}; {_MODEL_FIX}")
    unknown = sorted(set(doc) - set(_MODEL_KEYS))
    checks = [("format", doc.get("format") == FORMAT, f"expected {FORMAT!r}"),
              ("version", doc.get("version") == 1, "expected 1 (the only version)"),
              ("rig", doc.get("rig") in RIGS, f"expected one of {RIGS}"),
              ("nominal_without", isinstance(doc.get("nominal_without", []), list)
               and all(isinstance(n, str) and n in EFFECTS for n in doc.get("nominal_without", [])),
               f"expected a list of effect names from {tuple(EFFECTS)}"),
              ("speed_rpm", _is_speed(doc.get("speed_rpm")), "expected null or a finite speed >= 0 [rpm]"),
              ("effects", isinstance(doc.get("effects", []), list), "expected a list of "
               '{"name": ..., "parameters": {...}} objects')]
    for key, ok, fix in checks:
        if not ok:
            found = repr(doc[key]) if key in doc else "nothing (missing)"
            raise ModelFileError(path, key, found[:200], f"{fix}; {_MODEL_FIX}")
    if unknown:
        raise ModelFileError(path, unknown[0], repr(doc[unknown[0]])[:200],
                             f"unknown key; allowed keys are {_MODEL_KEYS}")
    return doc


def _apply_saved_effect(path: Path, k: int, e: object, params: RigParams) -> RigParams:
    key = f"effects[{k}]"
    if not (isinstance(e, dict) and set(e) == {"name", "parameters"} and isinstance(e["parameters"], dict)):
        raise ModelFileError(path, key, repr(e)[:200], 'expected {"name": <effect>, "parameters": {<name>: <number>}}')
    if not isinstance(e["name"], str) or e["name"] not in EFFECTS:
        raise ModelFileError(path, f"{key}.name", repr(e["name"]), f"unknown effect; allowed: {tuple(EFFECTS)}")
    effect, values = EFFECTS[e["name"]], e["parameters"]
    names = set(effect.parameter_names)
    for name in sorted(names ^ set(values)):
        what = "unknown parameter" if name in values else "missing parameter"
        raise ModelFileError(path, f"{key}.parameters.{name}", what,
                             f"effect {effect.name!r} takes exactly {sorted(names)}")
    for name, v in values.items():
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ModelFileError(path, f"{key}.parameters.{name}", repr(v), "expected a finite number (SI units)")
    try:
        return effect.apply_fn(params, effect.complete(params, values))
    except ValueError as exc:
        raise ModelFileError(path, f"{key}.parameters", exc, f"the values do not make a valid {effect.name!r}; "
                             f"see amb_env.model.effects.EFFECTS[{effect.name!r}].parameters") from exc


def load_augmented(path: str | Path) -> RigParams:
    """Parameter set of a saved augmented model or twin (for the simulator / ``gym.make``).

    Raises
    ------
    ModelFileError
        (a ``ValueError``) unreadable or non-object JSON, wrong ``format``/``version``,
        missing or unknown ``rig``, unknown effects, missing/unknown/non-finite
        parameters, or values the effect refuses; names the file, the key and the fix.
    """
    from amb_env.model.twin import is_twin, load_twin

    path = Path(path)
    try:
        twin = is_twin(json.loads(path.read_text(encoding="utf-8")))
    except (OSError, UnicodeDecodeError, ValueError):
        twin = False  # _read_model_doc names the problem
    if twin:  # a twin is a model file too
        return load_twin(path).params
    doc = _read_model_doc(path)
    params = without_effects(rig(doc["rig"]), doc.get("nominal_without", []))
    for k, e in enumerate(doc.get("effects", [])):
        params = _apply_saved_effect(path, k, e, params)
    return params
