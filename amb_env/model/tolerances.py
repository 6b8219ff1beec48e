"""Manufacturing and assembly tolerances of a rig: the table a fleet of units is drawn from.

Each :class:`Tolerance` row names one parameter of :class:`~amb_env.model.rigs.RigParams`
(or of the unit's disturbances), its nominal value (read from the rig), a distribution
with its spread, the unit and the reason for the spread. :func:`draw_values` turns one
random stream into a value per row, :func:`apply_values` writes them into a parameter set
(:func:`dataclasses.replace` on the frozen components) and a :class:`UnitDisturbances`.

Distributions and the meaning of ``spread`` (``s`` is the fleet's ``tolerance_scale``,
``z`` a standard normal clipped to ``|z| <= 3``, ``u`` uniform on [0, 1)):

=============  ==========================================  ==================================
distribution   spread                                      value
=============  ==========================================  ==================================
``normal``     relative standard deviation ``sigma``        ``nominal (1 + s sigma z)``
``lognormal``  standard deviation of ``ln`` ``sigma``       ``nominal exp(s sigma z)``
``uniform``    absolute range ``(lo, hi)``                  ``nominal + s (lo + (hi - lo) u -
                                                           nominal)``
``discrete``   ``((value, probability), ...)``              the value whose cumulative band
                                                           holds ``u``; the probabilities of
                                                           the non-nominal values times
                                                           ``min(s, 1)``
=============  ==========================================  ==================================

Rows with ``scaled=False`` (the phases of unbalance and runout) are not scaled: a phase
has no nominal, it is either fixed by the unit (any ``s > 0``) or drawn per run (the
nominal model, ``s = 0``, unit 0; the table's nominal 0 then stands for "per run").
Every row consumes exactly one variate of the stream, in table order, whatever ``s``
is, so a unit's draw at two scales differs only by the scale.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from functools import cache
from typing import Any

import numpy as np

from amb_env.model.rigs import RigParams, rig

__all__ = ["DISTRIBUTIONS", "Tolerance", "UnitDisturbances", "apply_values", "draw_values",
           "markdown_table", "nominal_values", "tolerance_table"]

DISTRIBUTIONS = ("normal", "uniform", "lognormal", "discrete")
Z_CLIP = 3.0  # normal and lognormal draws are clipped at this many standard deviations
NOMINAL_BALANCE_GRADE = 6.3  # [mm/s], DisturbanceConfig's default (G6.3, ISO 21940-11 pump impellers)
BAND_PHASE = (0.0, 2 * math.pi)
#: sigma of ln(grade): the neighbouring grades G2.5 and G16 at 2 sigma
BALANCE_GRADE_SIGMA_LN = math.log(6.3 / 2.5) / 2


@dataclass(frozen=True)
class Tolerance:
    """One row of the tolerance table.

    Parameters
    ----------
    parameter : str
        Dotted name, e.g. ``"bearing1.g0"``, ``"disk.impeller.mass"``, ``"disturbance.runout_m"``.
    nominal : float
        The rig's value [``unit``].
    distribution : str
        One of :data:`DISTRIBUTIONS` (see the module docstring for ``spread``).
    spread : float or tuple
        Relative sigma (``normal``), sigma of ``ln`` (``lognormal``), ``(lo, hi)`` in
        ``unit`` (``uniform``) or ``((value, probability), ...)`` (``discrete``).
    unit : str
        SI unit of ``nominal`` and of the drawn value.
    source : str
        Why this spread (standard, reference or engineering reason).
    scaled : bool
        ``False``: the fleet's ``tolerance_scale`` does not apply (phases).
    """

    parameter: str
    nominal: float
    distribution: str
    spread: Any  # float (normal, lognormal) or tuple (uniform, discrete): see above
    unit: str
    source: str
    scaled: bool = True

    def __post_init__(self) -> None:
        if self.distribution not in DISTRIBUTIONS:
            raise ValueError(f"Tolerance({self.parameter}).distribution = {self.distribution!r}: "
                             f"allowed values are {DISTRIBUTIONS}")
        if self.distribution == "discrete":
            probs = [p for _, p in self.spread]
            if abs(sum(probs) - 1.0) > 1e-9 or min(probs) < 0:
                raise ValueError(f"Tolerance({self.parameter}).spread = {self.spread!r}: probabilities "
                                 "must be >= 0 and sum to 1")

    def value(self, variate: float, scale: float) -> float:
        """The parameter's value for one standard variate (normal for ``normal`` and
        ``lognormal``, uniform [0, 1) otherwise) at ``tolerance_scale`` ``scale``."""
        s = scale if self.scaled else float(scale > 0)  # unscaled rows: all or (at 0) nothing
        if self.distribution == "normal":
            return self.nominal * (1.0 + s * self.spread * float(np.clip(variate, -Z_CLIP, Z_CLIP)))
        if self.distribution == "lognormal":
            return self.nominal * math.exp(s * self.spread * float(np.clip(variate, -Z_CLIP, Z_CLIP)))
        if self.distribution == "uniform":
            lo, hi = self.spread
            return self.nominal + s * (lo + (hi - lo) * variate - self.nominal)
        others = [(v, p * min(s, 1.0)) for v, p in self.spread if v != self.nominal]
        edge = 0.0
        for v, p in others:
            edge += p
            if variate < edge:
                return float(v)
        return float(self.nominal)

    def bounds(self) -> tuple[float, float]:
        """Smallest and largest value a draw at scale 1 can take [``unit``]."""
        if self.distribution == "discrete":
            vals = [v for v, _ in self.spread]
            return float(min(vals)), float(max(vals))
        return self.value(-Z_CLIP if self.distribution != "uniform" else 0.0, 1.0), \
            self.value(Z_CLIP if self.distribution != "uniform" else 1.0, 1.0)

    def as_dict(self) -> dict:
        """JSON-ready row ``{parameter, nominal, distribution, spread, unit, source}``."""
        spread = [list(x) if isinstance(x, tuple) else x for x in self.spread] \
            if isinstance(self.spread, tuple) else self.spread
        return dict(parameter=self.parameter, nominal=self.nominal, distribution=self.distribution,
                    spread=spread, unit=self.unit, source=self.source)


@dataclass(frozen=True)
class UnitDisturbances:
    """The disturbances that belong to a unit rather than to a run.

    Parameters
    ----------
    balance_grade_mm_s : float
        Residual unbalance as balance grade ``e Omega`` [mm/s] (ISO 21940-11).
    runout_m : float
        1x sensor runout amplitude [m] (2x: the config's ratio of it).
    unbalance_phase_rad : float or None
        Phase of the unbalance [rad]; ``None``: drawn per run (the nominal model).
    runout_phase_rad : tuple of 4 float or None
        Runout phases [rad]: plane 1 and plane 2 at 1x, then at 2x; ``None``: per run.
    """

    balance_grade_mm_s: float = NOMINAL_BALANCE_GRADE
    runout_m: float | None = None
    unbalance_phase_rad: float | None = None
    runout_phase_rad: tuple[float, float, float, float] | None = None

    def config(self, base: Any) -> Any:
        """``base`` (a :class:`~amb_env.sim.disturbances.DisturbanceConfig`) with this unit's
        unbalance grade, runout amplitude and phases (``dataclasses.replace``)."""
        return replace(base, balance_grade_mm_s=self.balance_grade_mm_s, runout_m=self.runout_m,
                       unbalance_phase_rad=self.unbalance_phase_rad, runout_phase_rad=self.runout_phase_rad)


def _rows(p: RigParams) -> list[tuple[Any, ...]]:
    """``(parameter, nominal, distribution, spread, unit, source[, scaled])`` of rig ``p``."""
    rows: list[tuple[Any, ...]] = []
    for b in (1, 2):
        brg = getattr(p, f"bearing{b}")
        rows += [
            (f"bearing{b}.g0", brg.g0, "normal", 0.015, "m",
             "+-3 % (2 sigma): stator bore and lamination-stack tolerance of ~15 um on a 0.5-0.6 mm gap, "
             "plus the retainer-bearing centring"),
            (f"bearing{b}.i0", brg.i0, "normal", 0.0075, "A",
             "+-1.5 % (2 sigma): calibration of the amplifier's current sensor (shunt/Hall, 1 % class)"),
            (f"bearing{b}.pole_area", brg.pole_area, "normal", 0.05, "m^2",
             "one factor on the magnet constant k: +-10 % (2 sigma) about theory from fringing, leakage flux "
             "and iron saturation (Schweitzer & Maslen, Magnetic Bearings, Springer 2009, ch. 3)"),
        ]
    rows += [
        ("sensor.gain", p.sensor.gain, "normal", 0.025, "m/m",
         "+-5 % (2 sigma): scale-factor tolerance of an eddy-current probe system (API 670)"),
    ]
    amp_bw = p.amplifier.bandwidth_hz
    if amp_bw is not None:  # an ideal amplifier has no bandwidth to scatter
        rows.append(("amplifier.bandwidth_hz", amp_bw, "uniform", (0.85 * amp_bw, 1.15 * amp_bw), "Hz",
                     "+-15 %: spread of the coil inductance (air gap, lamination stacking) that sets the "
                     "voltage-limited current bandwidth"))
    rows += [
        ("controller.delay_samples", float(p.controller.delay_samples), "discrete", ((1.0, 0.8), (2.0, 0.2)),
         "samples", "computation delay: 1 sample, 2 when the controller's firmware/timing runs late (estimate)"),
        ("seal.clearance", p.seal.clearance, "normal", 0.05, "m",
         "+-10 % (2 sigma): machining of a 0.2-0.3 mm radial gap (IT7 on both diameters ~ +-20 um)"),
        ("seal.length", p.seal.length, "normal", 0.01, "m", "+-2 % (2 sigma): turned length of the wear ring"),
        ("shaft.E", p.elements[0].E, "normal", 0.0125, "Pa",
         "+-2.5 % (2 sigma): Young's modulus of a steel heat (E and G scaled together)"),
        ("shaft.rho", p.elements[0].rho, "normal", 0.005, "kg/m^3", "+-1 % (2 sigma): steel density per heat"),
    ]
    rows += [(f"disk.{d.name}.mass", d.mass, "normal", 0.01, "kg",
              "+-2 % (2 sigma): casting/machining of the part (mass and inertias scaled together)")
             for d in p.disks]
    rows += [
        ("fluid_added_mass", p.fluid_added_mass, "normal", 0.10, "kg",
         "+-20 % (2 sigma): entrained liquid depends on impeller shroud gaps and casting"),
        ("housing.f0_hz", p.housing.f0_hz, "normal", 0.05, "Hz",
         "+-10 % (2 sigma): foundation, bolting and pipe connections of the installed housing"),
        ("housing.damping", p.housing.damping, "lognormal", 0.15, "-",
         "+-30 % (2 sigma, log): joint damping of the bolted housing scatters widely; log keeps it > 0"),
        ("housing.modal_mass", p.housing.modal_mass, "normal", 0.05, "kg",
         "+-10 % (2 sigma): with the housing frequency (installation)"),
        ("disturbance.balance_grade_mm_s", NOMINAL_BALANCE_GRADE, "lognormal", BALANCE_GRADE_SIGMA_LN, "mm/s",
         "residual unbalance about G6.3 (ISO 1940-1 / ISO 21940-11, pump impellers); 2 sigma band = the "
         "neighbouring grades G2.5 and G16 (grades step by a factor 2.5; the standard allows the next finer or "
         "coarser grade by application)"),
        ("disturbance.unbalance_phase_rad", 0.0, "uniform", BAND_PHASE, "rad",
         "angular position of the residual unbalance: random", False),
        ("disturbance.runout_m", p.sensor.runout, "uniform", (2.0e-6, 12.0e-6), "m",
         "combined mechanical and electrical runout of the probe track, 2-12 um (API 670 allows up to 25 % "
         "of the vibration limit, 6 um typical)"),
    ]
    rows += [(f"disturbance.runout_phase_{h}x_plane{b}", 0.0, "uniform", BAND_PHASE, "rad",
              "angular position of the runout pattern: random", False) for h in (1, 2) for b in (1, 2)]
    rows += [  # last: rows added here leave every earlier row's draw of a unit unchanged
        ("actuator.resistance", p.actuator.resistance, "normal", 0.05, "Ohm",
         "+-10 % (2 sigma): wire cross-section tolerance and copper temperature (20-45 degC is +10 %); "
         "enters only the voltage margin"),
        ("actuator.inductance", p.actuator.inductance, "normal", 0.075, "H",
         "+-15 % (2 sigma): air gap, lamination stacking and leakage flux, as the amplifier bandwidth row; "
         "enters only the voltage margin"),
    ]
    rows += _joint_rows(p)  # appended last: the draws of the rows above stay as they were
    return rows


def _joint_rows(p: RigParams) -> list[tuple[Any, ...]]:
    """The impeller hub joint (:mod:`amb_env.model.joint`; docs/physics_parameters.md, sec. 12a)."""
    j = p.joint
    return [
        ("joint.clamped_radial_stiffness", j.clamped_radial_stiffness, "lognormal", 0.25, "N/m",
         "+-50 % (2 sigma, log): the clamping preload of a torque-tightened nut scatters by about +-25 % "
         "(VDI 2230-1) and the face contact stiffness with it; the clamped joint stays rigid either way"),
        ("joint.clamped_tilt_stiffness", j.clamped_tilt_stiffness, "lognormal", 0.25, "N m/rad",
         "as the radial stiffness (same preload, same contact)"),
        ("joint.loose_radial_stiffness", j.loose_radial_stiffness, "lognormal", 0.35, "N/m",
         "+-100 % (2 sigma, log): a loose hub's contact on its fit depends on the fit clearance, the key "
         "and the axial thrust (estimate)"),
        ("joint.loose_tilt_stiffness", j.loose_tilt_stiffness, "lognormal", 0.35, "N m/rad",
         "as the loose radial stiffness"),
        ("joint.loose_loss_factor", j.loose_loss_factor, "lognormal", 0.3, "-",
         "+-80 % (2 sigma, log): friction damping of a slipping joint scatters with surface state and "
         "lubrication (Gaul & Nitsche 2001)"),
        ("joint.fit_clearance", j.fit_clearance, "uniform", (9e-6, 50e-6), "m",
         "ISO 286-2 H7/g6 on a 40-50 mm seat: 9-50 um diametral clearance"),
    ]


@cache
def tolerance_table(rig_name: str) -> tuple[Tolerance, ...]:
    """The tolerance rows of rig ``"A"`` or ``"B"``, nominal values read from :func:`rig`."""
    return tuple(Tolerance(*row) for row in _rows(rig(rig_name)))


def nominal_values(rig_name: str) -> dict[str, float]:
    """``{parameter: nominal}`` of the table."""
    return {t.parameter: t.nominal for t in tolerance_table(rig_name)}


def draw_values(rig_name: str, rng: np.random.Generator, scale: float = 1.0) -> dict[str, float]:
    """One draw of every row, ``{parameter: value}``; exactly one variate per row, in order."""
    if not (math.isfinite(scale) and scale >= 0):
        raise ValueError(f"tolerance_scale = {scale!r}: must be finite and >= 0 (0 = nominal, 1 = the table)")
    out = {}
    for t in tolerance_table(rig_name):
        variate = rng.standard_normal() if t.distribution in ("normal", "lognormal") else rng.random()
        out[t.parameter] = t.value(float(variate), scale)
    return out


def _scale_elements(p: RigParams, **factors: float) -> RigParams:
    els = tuple(replace(e, **{k: getattr(e, k) * f for k, f in factors.items()}) for e in p.elements)
    return replace(p, elements=els)


def _set_disk(p: RigParams, name: str, mass: float) -> RigParams:
    disks = []
    for d in p.disks:
        if d.name == name:
            f = mass / d.mass
            d = replace(d, mass=mass, Ip=d.Ip * f, Id=d.Id * f)
        disks.append(d)
    return replace(p, disks=tuple(disks))


def _setter(name: str) -> Callable[[RigParams, float], RigParams]:
    comp, _, field = name.partition(".")
    if comp == "shaft":
        def set_shaft(p: RigParams, v: float) -> RigParams:
            f = v / p.elements[0].E if field == "E" else v / p.elements[0].rho
            return _scale_elements(p, E=f, G=f) if field == "E" else _scale_elements(p, rho=f)
        return set_shaft
    if comp == "disk":
        return lambda p, v: _set_disk(p, field.rsplit(".", 1)[0], v)
    if comp == "fluid_added_mass":
        return lambda p, v: replace(p, fluid_added_mass=v)
    if comp == "controller":
        return lambda p, v: replace(p, controller=replace(p.controller, delay_samples=int(round(v))))
    return lambda p, v: replace(p, **{comp: replace(getattr(p, comp), **{field: v})})


def apply_values(params: RigParams, values: Mapping[str, float]) -> tuple[RigParams, UnitDisturbances]:
    """Write drawn values into ``params`` and collect the unit's disturbances.

    Parameters
    ----------
    params : RigParams
        The rig to start from (normally ``rig(name)``).
    values : mapping
        ``{parameter: value}`` as from :func:`draw_values`; every name must be a row of
        the rig's table (a missing row keeps its nominal value).

    Raises
    ------
    KeyError
        A name that is no row of the table.
    """
    known = {t.parameter for t in tolerance_table(params.name)}
    dist: dict[str, float] = {}
    for name, v in values.items():
        if name not in known:
            raise KeyError(f"tolerance parameter {name!r}: not in rig {params.name}'s table; "
                           f"known are {sorted(known)}")
        if name.startswith("disturbance."):
            dist[name.split(".", 1)[1]] = float(v)
        else:
            params = _setter(name)(params, float(v))
    keys = [f"runout_phase_{h}x_plane{b}" for h in (1, 2) for b in (1, 2)]
    phases = (dist[keys[0]], dist[keys[1]], dist[keys[2]], dist[keys[3]]) if all(k in dist for k in keys) else None
    return params, UnitDisturbances(
        balance_grade_mm_s=dist.get("balance_grade_mm_s", NOMINAL_BALANCE_GRADE),
        runout_m=dist.get("runout_m"),
        unbalance_phase_rad=dist.get("unbalance_phase_rad"),
        runout_phase_rad=phases,
    )


def markdown_table(rig_name: str) -> str:
    """The table of one rig as Markdown (``docs/tolerances.md`` is made of these)."""
    lines = [f"### Rig {rig_name}", "",
             "| parameter | nominal | unit | distribution | spread | source |",
             "| --- | --- | --- | --- | --- | --- |"]
    for t in tolerance_table(rig_name):
        if t.distribution == "discrete":
            spread = ", ".join(f"{v:g} (p {p:g})" for v, p in t.spread)
        elif t.distribution == "uniform":
            spread = f"[{t.spread[0]:.4g}, {t.spread[1]:.4g}]"
        else:
            spread = f"sigma {t.spread:g}" + (" (relative)" if t.distribution == "normal" else " (of ln)")
        scaled = "" if t.scaled else " Not scaled."
        lines.append(f"| `{t.parameter}` | {t.nominal:.6g} | {t.unit} | {t.distribution} | {spread} | "
                     f"{t.source}.{scaled} |")
    return "\n".join(lines)


def docs_markdown() -> str:
    """The text of ``docs/tolerances.md``: both rigs' tables, generated from this module
    (``python -m amb_env.model.tolerances > docs/tolerances.md``; a test checks the file)."""
    from amb_env.model.rigs import RIGS

    head = ("# Tolerance tables of the fleet\n\n"
            "Generated by `python -m amb_env.model.tolerances > docs/tolerances.md` from\n"
            "`amb_env/model/tolerances.py` (`tests/test_tolerances.py` checks that this file is current).\n"
            "A unit of the fleet (`amb_env/model/fleet.py`) is one draw of every row; `tolerance_scale`\n"
            "multiplies every spread (0 = the nominal rig). Spreads: `normal` relative sigma (clipped at\n"
            "3 sigma), `lognormal` sigma of ln, `uniform` absolute range, `discrete` values with\n"
            "probabilities. The `+-` figures in the sources are 2 sigma bands.\n")
    return head + "\n" + "\n\n".join(markdown_table(r) for r in RIGS) + "\n"


if __name__ == "__main__":
    print(docs_markdown(), end="")
