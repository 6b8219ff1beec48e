"""Validated configuration of the AMB pump environments (the ``gym.make`` kwargs)."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from amb_env.channels import FAULT_STATES
from amb_env.envs.costs import CostConfig
from amb_env.model.fleet import SPLITS
from amb_env.model.rigs import REFERENCE_TEMPERATURE_C, RIGS
from amb_env.model.variants import FLOW_GRID_REL, SEVERITY_GRID, SPEED_GRID_RPM

FAULTS = FAULT_STATES[1:]
FEATURES = ("multi_model", "transfer_factor", "raw")
#: The paper's periodic multi-model bank needs a test signal periodic in the block.
TEST_SIGNALS = ("multisine",)
#: Water temperatures an episode can draw [degC] (the plant is built per level).
TEMPERATURE_GRID_C: tuple[float, ...] = tuple(float(t) for t in range(10, 61, 10))
#: The realistic world of ``AMBPump-v1`` (kwargs on top of the defaults, the ideal world).
FLEET_WORLD = dict(unit="random", flow_range_rel=(0.5, 1.3), temperature_range_c=(10.0, 60.0))
IDEAL_WORLD = dict(unit=None, flow_range_rel=(1.0, 1.0),
                   temperature_range_c=(REFERENCE_TEMPERATURE_C, REFERENCE_TEMPERATURE_C))


def _bad(name: str, value: object, allowed: str) -> ValueError:
    return ValueError(f"{name} = {value!r}: {allowed}")


def _range(name: str, value: object, lo: float, hi: float) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in value)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise _bad(name, value, f"must be a (low, high) pair within [{lo}, {hi}]") from None
    if not (lo <= a <= b <= hi):
        raise _bad(name, value, f"must satisfy {lo} <= low <= high <= {hi}")
    return a, b


@dataclass(frozen=True)
class EnvConfig:
    """Everything an episode depends on. See :class:`amb_env.envs.AMBPumpEnv` for meanings."""

    rig: str = "A"
    episode_blocks: int = 60
    fault_menu: tuple[str, ...] = FAULTS
    p_no_fault: float = 0.25
    severity_range: tuple[float, float] = (0.2, 1.0)
    speed_range_rpm: tuple[float, float] = (2000.0, 3000.0)
    onset_range_s: tuple[float, float] = (0.25, 1.5)
    p_incipient: float = 0.3
    ramp_range_s: tuple[float, float] = (0.25, 1.0)
    test_signal: str = "multisine"
    test_amplitude_a: float = 0.25
    test_seed: int = 0
    noise_scale: float = 1.0
    features: tuple[str, ...] = ("multi_model", "transfer_factor")
    flatten: bool = False
    tf_format: str = "re_im"
    raw_decimation: int = 10
    average_blocks: int = 4
    costs: CostConfig = field(default_factory=CostConfig)
    model: str | None = None
    unit: int | str | None = None
    fleet_split: str = "train"
    fleet_size: int = 8
    tolerance_scale: float = 1.0
    flow_range_rel: tuple[float, float] = IDEAL_WORLD["flow_range_rel"]
    temperature_range_c: tuple[float, float] = IDEAL_WORLD["temperature_range_c"]
    ideal: bool = False
    blas_threads: int | None = 1
    malloc_tuning: bool = True

    def __post_init__(self) -> None:
        self._check_scenario()
        self._check_signals()
        self._check_fleet()
        object.__setattr__(self, "costs", CostConfig.from_kwarg(self.costs))

    def _check_scenario(self) -> None:
        if self.rig not in RIGS:
            raise _bad("rig", self.rig, f"allowed values are {RIGS}")
        if not (isinstance(self.episode_blocks, int | np.integer) and self.episode_blocks >= 1):
            raise _bad("episode_blocks", self.episode_blocks, "must be an integer >= 1")
        menu = tuple(self.fault_menu)
        if not menu or any(f not in FAULTS for f in menu):
            raise _bad("fault_menu", self.fault_menu, f"must be a non-empty subset of {FAULTS}")
        object.__setattr__(self, "fault_menu", menu)
        for name in ("p_no_fault", "p_incipient"):
            if not 0 <= getattr(self, name) <= 1:
                raise _bad(name, getattr(self, name), "must be in [0, 1]")
        sev = _range("severity_range", self.severity_range, 0.0, 1.0)
        if sev[0] <= 0:
            raise _bad("severity_range", self.severity_range, "severities must be in (0, 1]")
        if not self.severity_levels_for(sev):
            raise _bad("severity_range", self.severity_range, f"contains no grid level of {SEVERITY_GRID}")
        object.__setattr__(self, "severity_range", sev)
        object.__setattr__(self, "speed_range_rpm", _range("speed_range_rpm", self.speed_range_rpm,
                                                           SPEED_GRID_RPM[0], SPEED_GRID_RPM[-1]))
        object.__setattr__(self, "onset_range_s", _range("onset_range_s", self.onset_range_s, 0.0, 1e6))
        object.__setattr__(self, "ramp_range_s", _range("ramp_range_s", self.ramp_range_s, 0.0, 1e6))

    def _check_signals(self) -> None:
        if self.test_signal not in TEST_SIGNALS:
            raise _bad("test_signal", self.test_signal, f"allowed values are {TEST_SIGNALS}")
        for name in ("test_amplitude_a", "noise_scale"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0) or (name == "test_amplitude_a" and v == 0):
                raise _bad(name, v, "must be a finite number > 0" if name == "test_amplitude_a" else ">= 0")
        feats = (self.features,) if isinstance(self.features, str) else tuple(self.features)
        if not feats or any(f not in FEATURES for f in feats) or len(set(feats)) != len(feats):
            raise _bad("features", self.features, f"must be distinct values from {FEATURES}")
        object.__setattr__(self, "features", feats)
        if self.tf_format not in ("re_im", "mag_phase"):
            raise _bad("tf_format", self.tf_format, "allowed values are ('re_im', 'mag_phase')")
        if not (isinstance(self.average_blocks, int | np.integer) and 1 <= self.average_blocks <= 100):
            raise _bad("average_blocks", self.average_blocks, "must be an integer in [1, 100]")
        bt = self.blas_threads
        if bt is not None and not (isinstance(bt, int | np.integer) and not isinstance(bt, bool) and bt >= 1):
            raise _bad("blas_threads", bt, "must be an integer >= 1, or None to leave BLAS as it is")
        if not isinstance(self.malloc_tuning, bool | np.bool_):
            raise _bad("malloc_tuning", self.malloc_tuning, "must be True or False")
        if self.raw_decimation not in (1, 2, 5, 10, 25, 50):
            raise _bad("raw_decimation", self.raw_decimation, "allowed values are (1, 2, 5, 10, 25, 50)")

    def _check_fleet(self) -> None:
        if not isinstance(self.ideal, bool | np.bool_):
            raise _bad("ideal", self.ideal, "must be True (the nominal plant at the nominal operating point) or False")
        if self.model == "nominal":
            object.__setattr__(self, "model", None)
        if self.model is not None and not isinstance(self.model, str):
            raise _bad("model", self.model, "must be None or 'nominal' (detectors on the nominal model), or the "
                       "path of an augmented model from scripts/discrepancy.py")
        self._check_unit()
        if self.fleet_split not in SPLITS:
            raise _bad("fleet_split", self.fleet_split, f"allowed values are {SPLITS}")
        n = self.fleet_size
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise _bad("fleet_size", n, "must be an integer >= 1 (units of fleet_split drawn from)")
        ts = self.tolerance_scale
        if isinstance(ts, bool) or not isinstance(ts, int | float | np.floating) or not (np.isfinite(ts) and ts >= 0):
            raise _bad("tolerance_scale", ts, "must be a finite number >= 0 (0 = nominal, 1 = the tolerance table)")
        object.__setattr__(self, "tolerance_scale", float(ts))
        flow = _range("flow_range_rel", self.flow_range_rel, FLOW_GRID_REL[0], FLOW_GRID_REL[-1])
        temp = _range("temperature_range_c", self.temperature_range_c, TEMPERATURE_GRID_C[0], TEMPERATURE_GRID_C[-1])
        object.__setattr__(self, "flow_range_rel", flow)
        object.__setattr__(self, "temperature_range_c", temp)
        if not self.flows_rel:
            raise _bad("flow_range_rel", flow, f"contains no grid level of {FLOW_GRID_REL}")
        if not self.temperatures_c:
            raise _bad("temperature_range_c", temp, f"contains no grid level of {TEMPERATURE_GRID_C} degC")
        if self.ideal:  # the nominal plant at the nominal point, whatever the fleet kwargs say
            for name, value in IDEAL_WORLD.items():
                object.__setattr__(self, name, value)

    def _check_unit(self) -> None:
        u = self.unit
        if isinstance(u, bool) or not (u is None or isinstance(u, str | int | np.integer)) or (
                isinstance(u, int | np.integer) and u < 0) or u == "":
            raise _bad("unit", u, "must be None (the nominal model), a unit id >= 0, 'random' (a unit per "
                       "episode from fleet_split) or the path of a unit JSON from Unit.save")
        if isinstance(u, np.integer):
            object.__setattr__(self, "unit", int(u))

    @property
    def fleet(self) -> bool:
        """True when episodes leave the ideal world (a unit, another flow or temperature):
        the plant variants are then built per episode (:class:`~amb_env.envs.core.PumpBatch`)."""
        return not (self.unit is None and self.flows_rel == (1.0,)
                    and self.temperatures_c == (REFERENCE_TEMPERATURE_C,))

    @property
    def flows_rel(self) -> tuple[float, ...]:
        """Grid flows an episode can draw, relative to the nominal flow [-]."""
        lo, hi = self.flow_range_rel
        return tuple(g for g in FLOW_GRID_REL if lo - 1e-9 <= g <= hi + 1e-9)

    @property
    def temperatures_c(self) -> tuple[float, ...]:
        """Grid water temperatures an episode can draw [degC]."""
        lo, hi = self.temperature_range_c
        return tuple(g for g in TEMPERATURE_GRID_C if lo - 1e-9 <= g <= hi + 1e-9)

    @staticmethod
    def severity_levels_for(rng: tuple[float, float]) -> tuple[float, ...]:
        return tuple(g for g in SEVERITY_GRID if rng[0] - 1e-9 <= g <= rng[1] + 1e-9)

    @cached_property
    def severity_levels(self) -> tuple[float, ...]:
        """Grid severities an episode can draw (faults are simulated on this grid)."""
        return self.severity_levels_for(self.severity_range)

    @cached_property
    def speeds_rpm(self) -> tuple[float, ...]:
        """Grid speeds an episode can draw."""
        lo, hi = self.speed_range_rpm
        inside = tuple(s for s in SPEED_GRID_RPM if lo - 1e-9 <= s <= hi + 1e-9)
        return inside or (min(SPEED_GRID_RPM, key=lambda s: abs(s - (lo + hi) / 2)),)
