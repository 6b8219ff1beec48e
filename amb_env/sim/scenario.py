"""Fault scenarios of one run: operating point and a sequence of fault events.

A :class:`Scenario` holds a constant operating point and zero or more
:class:`FaultEvent` in time order. Before the first event the pump is in the
``reference`` state; each event *replaces* the previous state from its onset on. An
event is abrupt (``ramp_s = 0``: full severity at the onset) or incipient (severity
rises linearly from 0 at the onset to ``severity`` at ``onset_s + ramp_s``).

CLI syntax (``scripts/make_measurement.py --fault``): ``NAME:SEVERITY[@ONSET_S]``,
optionally ``NAME:SEVERITY@ONSET_S+RAMP_S`` for an incipient fault, e.g.
``wear:0.6@1.5`` or ``loose_nut:1.0@2+3``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from amb_env.channels import ALL_STATES, FAULT_STATES

__all__ = ["FaultEvent", "Scenario", "draw_scenario", "parse_fault"]

FAULTS = tuple(s for s in FAULT_STATES if s != "reference")


def _fail(owner: str, name: str, value: object, rule: str) -> ValueError:
    return ValueError(f"{owner}.{name} = {value!r}: {rule}")


def _finite(owner: str, name: str, value: object, minimum: float, strict: bool = False) -> None:
    if (not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value)
            or value < minimum or (strict and value == minimum)):
        rule = f"must be a finite number {'>' if strict else '>='} {minimum}"
        raise _fail(owner, name, value, rule)


@dataclass(frozen=True)
class FaultEvent:
    """One fault onset.

    Parameters
    ----------
    state : str
        One of :data:`amb_env.channels.ALL_STATES` (``reference`` = repaired; the
        component faults after the menu are test-only).
    severity : float
        Final severity in (0, 1] [-] (ignored, stored as 0, for ``reference``).
    onset_s : float
        Onset time [s] from the start of the run, >= 0.
    ramp_s : float
        Ramp duration [s]; 0 = abrupt.
    """

    state: str
    severity: float
    onset_s: float
    ramp_s: float = 0.0

    def __post_init__(self) -> None:
        if self.state not in ALL_STATES:
            raise _fail("FaultEvent", "state", self.state, f"allowed values are {ALL_STATES}")
        if self.state == "reference":
            object.__setattr__(self, "severity", 0.0)
        else:
            _finite("FaultEvent", "severity", self.severity, 0.0, strict=True)
            if self.severity > 1:
                raise _fail("FaultEvent", "severity", self.severity, "must be in (0, 1]")
        _finite("FaultEvent", "onset_s", self.onset_s, 0.0)
        _finite("FaultEvent", "ramp_s", self.ramp_s, 0.0)

    def severity_at(self, t: np.ndarray | float) -> np.ndarray | np.float64:
        """Severity of this event at times ``t`` [s] (0 before onset) [-]."""
        if isinstance(t, float):  # scalar path: the same IEEE operations without numpy
            if self.ramp_s == 0:
                return np.float64(self.severity if t >= self.onset_s else 0.0)
            return np.float64(self.severity * min(max((t - self.onset_s) / self.ramp_s, 0.0), 1.0))
        t = np.asarray(t, dtype=float)
        if self.ramp_s == 0:
            return np.where(t >= self.onset_s, self.severity, 0.0)
        return self.severity * np.clip((t - self.onset_s) / self.ramp_s, 0.0, 1.0)


@dataclass(frozen=True)
class Scenario:
    """Operating point and fault events of one run.

    Parameters
    ----------
    events : tuple of FaultEvent
        Sorted by strictly increasing ``onset_s``; a ramp must end before the next onset.
    speed_rpm : float
        Shaft speed [rpm] (> 0).
    flow_m3h : float or None
        Volume flow [m^3/h] (> 0); ``None`` = the rig's nominal flow.
    """

    events: tuple[FaultEvent, ...] = ()
    speed_rpm: float = 2500.0
    flow_m3h: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "events", tuple(self.events))
        for k, e in enumerate(self.events):
            if not isinstance(e, FaultEvent):
                raise _fail("Scenario", f"events[{k}]", e, "must be a FaultEvent")
            if k and e.onset_s <= self.events[k - 1].onset_s:
                raise _fail("Scenario", f"events[{k}].onset_s", e.onset_s,
                            "onsets must be strictly increasing")
            if k and self.events[k - 1].onset_s + self.events[k - 1].ramp_s > e.onset_s:
                raise _fail("Scenario", f"events[{k - 1}].ramp_s", self.events[k - 1].ramp_s,
                            f"the ramp must end before the next onset at {e.onset_s} s")
        _finite("Scenario", "speed_rpm", self.speed_rpm, 0.0, strict=True)
        if self.flow_m3h is not None:
            _finite("Scenario", "flow_m3h", self.flow_m3h, 0.0, strict=True)

    def event_index_at(self, t: np.ndarray | float) -> np.ndarray:
        """Index of the active event at times ``t`` [s]; -1 before the first onset."""
        onsets = np.array([e.onset_s for e in self.events], dtype=float)
        return np.searchsorted(onsets, np.asarray(t, dtype=float), side="right") - 1

    def state_at(self, t: np.ndarray | float) -> np.ndarray:
        """Index into :data:`~amb_env.channels.ALL_STATES` at times ``t`` [s] (int64)."""
        codes = np.array([0] + [ALL_STATES.index(e.state) for e in self.events], np.int64)
        return codes[self.event_index_at(t) + 1]

    def severity_at(self, t: np.ndarray | float) -> np.ndarray:
        """Severity [-] at times ``t`` [s] (0 in the reference state)."""
        t = np.asarray(t, dtype=float)
        k = self.event_index_at(t)
        out = np.zeros(t.shape)
        for j, e in enumerate(self.events):
            sel = k == j
            out[sel] = e.severity_at(t[sel])
        return out

    def time_since_onset_at(self, t: np.ndarray | float) -> np.ndarray:
        """Time since the active event's onset [s]; NaN before the first onset."""
        t = np.asarray(t, dtype=float)
        k = self.event_index_at(t)
        onsets = np.array([np.nan] + [e.onset_s for e in self.events])
        return t - onsets[k + 1]


def parse_fault(spec: str) -> FaultEvent:
    """Parse ``NAME:SEVERITY[@ONSET_S[+RAMP_S]]`` into a :class:`FaultEvent`.

    The onset defaults to 0 s and the ramp to 0 s (abrupt).
    """
    syntax = "expected NAME:SEVERITY[@ONSET_S[+RAMP_S]], e.g. wear:0.5@1.0"
    name, sep, rest = str(spec).strip().partition(":")
    if not sep or not rest:
        raise ValueError(f"--fault {spec!r}: {syntax}")
    sev_text, _, time_text = rest.partition("@")
    onset_text, _, ramp_text = time_text.partition("+")
    try:
        sev = float(sev_text)
        onset = float(onset_text) if onset_text else 0.0
        ramp = float(ramp_text) if ramp_text else 0.0
    except ValueError:
        raise ValueError(f"--fault {spec!r}: severity, onset and ramp must be numbers; "
                         f"{syntax}") from None
    try:
        return FaultEvent(name.strip(), sev, onset, ramp)
    except ValueError as exc:
        raise ValueError(f"--fault {spec!r}: {exc}") from None


def draw_scenario(rng: np.random.Generator, fault_menu: Sequence[str] = FAULTS,
                  severity_range: tuple[float, float] = (0.2, 1.0),
                  speed_range: tuple[float, float] = (1500.0, 3000.0),
                  flow_range: tuple[float, float] | None = None,
                  onset_range: tuple[float, float] = (0.0, 1.0),
                  p_no_fault: float = 0.25, p_incipient: float = 0.3,
                  ramp_range: tuple[float, float] = (0.5, 2.0)) -> Scenario:
    """Draw a random single-fault scenario.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness (the only one).
    fault_menu : sequence of str
        Fault states to choose from, uniformly.
    severity_range, speed_range, flow_range, onset_range, ramp_range : (float, float)
        Uniform ranges of severity [-], speed [rpm], flow [m^3/h], onset [s] and ramp
        duration [s]. ``flow_range=None`` keeps the rig's nominal flow.
    p_no_fault : float
        Probability of a run without fault.
    p_incipient : float
        Probability that a fault is incipient (ramped) rather than abrupt.
    """
    for name, p in (("p_no_fault", p_no_fault), ("p_incipient", p_incipient)):
        if not 0 <= p <= 1:
            raise ValueError(f"draw_scenario.{name} = {p!r}: must be in [0, 1]")
    if not fault_menu or any(f not in FAULTS for f in fault_menu):
        raise ValueError(f"draw_scenario.fault_menu = {fault_menu!r}: non-empty subset of {FAULTS}")
    speed = float(rng.uniform(*speed_range))
    flow = None if flow_range is None else float(rng.uniform(*flow_range))
    if rng.random() < p_no_fault:
        return Scenario((), speed, flow)
    state = str(fault_menu[int(rng.integers(len(fault_menu)))])
    sev = float(rng.uniform(*severity_range))
    onset = float(rng.uniform(*onset_range))
    ramp = float(rng.uniform(*ramp_range)) if rng.random() < p_incipient else 0.0
    return Scenario((FaultEvent(state, sev, onset, ramp),), speed, flow)
