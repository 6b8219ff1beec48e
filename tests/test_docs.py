"""The documentation agrees with the code: parameter values, module paths, no outside citations.

``docs/physics_parameters.md`` quotes the model's parameters; each quoted value is
recomputed here from the code, so changing a default without updating the page fails.
Every repository path and dotted ``amb_env`` / ``detectors`` / ``agents`` name in
``docs/*.md`` must exist, and no file may cite notes that are not in the repository.
"""

from __future__ import annotations

import importlib
import math
import re
from pathlib import Path

import pytest

import amb_env

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PHYSICS = DOCS / "physics_parameters.md"
_DOTTED = re.compile(r"(?<![\w/.])((?:amb_env|detectors|agents)(?:\.[A-Za-z_]\w*)+)")
_PATH = re.compile(r"(?<![\w.])((?:amb_env|detectors|agents|scripts|tests|docs|tools)/[\w./{},-]*[\w}])")
_LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def _sci(x: float) -> str:
    """``2.63e5`` style: three significant digits, exponent without sign or padding."""
    exp = math.floor(math.log10(abs(x)))
    return f"{x / 10**exp:.2f}e{exp}"


def _sig3(x: float) -> str:
    """An integer rounded to three significant digits (``4504 -> 4500``)."""
    exp = math.floor(math.log10(abs(x))) - 2
    return str(int(round(x / 10**exp) * 10**exp))


def _quoted_values() -> list[str]:
    """Every string that physics_parameters.md must contain, computed from the code."""
    from amb_env.model.analysis import ISO_14839_ZONES
    from amb_env.model.faults import WEAR_CLEARANCE_GAIN
    from amb_env.model.rigs import rig
    from amb_env.sim.disturbances import DisturbanceConfig, unbalance_force
    from amb_env.sim.signals import DEFAULT_AMPLITUDE_A

    a, b = rig("A"), rig("B")
    out = []
    for name, get, fmt in (
        ("air gap g0", lambda p: p.bearing1.g0 * 1e3, "{:.2f} mm"),
        ("bias current i0", lambda p: p.bearing1.i0, "{:.1f} A"),
        ("turns N per electromagnet", lambda p: p.bearing1.turns, "{}"),
        ("pole face area A", lambda p: p.bearing1.pole_area * 1e4, "{:.3} cm²"),
        ("ki (derived)", lambda p: p.bearing1.ki, "{:.0f} N/A"),
        ("ks (derived)", lambda p: p.bearing1.ks / 1e6, "{:.2f} MN/m"),
        ("peak force ki i0 (derived)", lambda p: p.bearing1.peak_force, "{:.0f} N"),
        ("seal radius R", lambda p: p.seal.radius * 1e3, "{:.0f} mm"),
        ("seal length L", lambda p: p.seal.length * 1e3, "{:.0f} mm"),
        ("radial clearance C", lambda p: p.seal.clearance * 1e3, "{:.2f} mm"),
        ("entrance loss ξ", lambda p: p.seal.entrance_loss, "{:g}"),
        ("frequency f0", lambda p: p.housing.f0_hz, "{:.0f} Hz"),
        ("damping D_LG", lambda p: p.housing.damping * 100, "{:.0f} %"),
    ):
        out.append(f"| {name} | {fmt.format(get(a))} | {fmt.format(get(b))} |")
    for label, p in (("rig A", a), ("rig B", b)):
        sc = p.seal.coefficients(p.head_nominal_m, p.nominal.speed_rpm)
        out.append(f"| {label} | {_sci(sc.K)} | {_sci(sc.k)} | {_sig3(sc.C)} | {_sig3(sc.c)} | {sc.M:.2f} |")
        for plane in (1, 2):
            c = getattr(p.controller, f"plane{plane}")
            out.append(f"| {label}, plane {plane} | {_sci(c.kp)} | {c.Ti:g} | {c.Td * 1e3:.2f} | {c.N:g} | "
                       f"{c.f_lp_hz:.0f}")
        out.append(f"{p.housing.modal_mass:.0f} kg")
    by_name = {r: {d.name: d.mass for d in rig(r).disks} for r in ("A", "B")}
    out.append(f"| impeller | {by_name['A']['impeller']:g} | {by_name['B']['impeller']:.1f} |")
    cfg, s = DisturbanceConfig(), a.sensor
    out += [
        f"| bandwidth 1 / (2π T_SR) | {a.amplifier.bandwidth_hz / 1e3:.1f} kHz |",
        f"| bandwidth | {s.bandwidth_hz / 1e3:.0f} kHz, first order |",
        f"| noise | {s.noise_rms * 1e6:.1f} µm RMS",
        f"{s.runout * 1e6:.0f} µm amplitude at 1×, {s.runout * cfg.runout_2x_ratio * 1e6:.0f} µm at 2×",
        f"{a.seal.head_fraction:.2f} ρ g H",
        f"fs = {a.controller.fs / 1e3:.0f} kHz",
        f"grade G{cfg.balance_grade_mm_s:g}",
        f"{unbalance_force(a, 2500.0, cfg.balance_grade_mm_s):.1f} N (rig A), "
        f"{unbalance_force(b, 2500.0, cfg.balance_grade_mm_s):.1f} N (rig B)",
        f"{cfg.hydraulic_rms_n:.0f} N RMS per direction below {cfg.hydraulic_band_hz:.0f} Hz",
        f"{DEFAULT_AMPLITUDE_A:.2f} A peak per axis",
        f"{a.fluid_added_mass:g} kg (rig A), {b.fluid_added_mass:g} kg (rig B)",
        f"{a.shaft_damping * 100:.1f} %",
        f"seal clearance × (1 + {WEAR_CLEARANCE_GAIN:g} s)",
        "k(s) = k_clamped^(1 − s) k_loose^s",
        f"clamped: radial {a.joint.clamped_radial_stiffness:.3g} N/m, tilt {a.joint.clamped_tilt_stiffness:.3g} "
        "N m/rad",
        *(f"rig {q.name}, loose: radial {q.joint.loose_radial_stiffness:.3g} N/m, tilt "
          f"{q.joint.loose_tilt_stiffness:.3g} N m/rad" for q in (a, b)),
        f"loss factor {a.joint.loose_loss_factor:g} s",
        f"fit clearance {a.joint.fit_clearance * 1e6:.0f} µm",
        f"E = {a.elements[0].E / 1e9:.0f} GPa, G = {a.elements[0].G / 1e9:.0f} GPa, "
        f"ρ = {a.elements[0].rho:.0f} kg/m³",
        "zone " + ", ".join(f"{z} below {lim:.1f} ({20 * math.log10(lim):.2g} dB)" for z, lim in ISO_14839_ZONES),
    ]
    return out


@pytest.mark.parametrize("text", _quoted_values())
def test_physics_parameters_quote_the_code(text):
    page = " ".join(PHYSICS.read_text(encoding="utf-8").split())
    assert " ".join(text.split()) in page, f"docs/physics_parameters.md does not quote {text!r}: update the page"


def _resolves(name: str) -> bool:
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for attr in parts[i:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


@pytest.mark.parametrize("doc", sorted(DOCS.glob("*.md")), ids=lambda p: p.name)
def test_doc_references_exist(doc):
    text = doc.read_text(encoding="utf-8")
    env_ids = {amb_env.ENV_ID, amb_env.ACTIVE_ENV_ID, amb_env.FLEET_ENV_ID}
    missing = [p for p in _PATH.findall(text) if "{" not in p and p not in env_ids and not (ROOT / p).exists()]
    missing += [p for p in _LINK.findall(text) if "://" not in p and not (doc.parent / p).exists()]
    unresolved = [n for n in set(_DOTTED.findall(text)) if not _resolves(n)]
    assert not missing and not unresolved, f"{doc.name}: missing paths {missing}, unresolved names {unresolved}"


def test_no_citation_of_notes_outside_the_repository():
    marker = "DESIGN" + ".md"  # split so that this file does not match itself
    files = [p for pattern in ("*.py", "*.md") for p in ROOT.rglob(pattern)
             if ".venv" not in p.parts and ".git" not in p.parts]
    hits = [str(p.relative_to(ROOT)) for p in files if marker in p.read_text(encoding="utf-8", errors="replace")]
    assert not hits, f"{hits} cite {marker}, which is not part of the repository: cite docs/ or the source"
