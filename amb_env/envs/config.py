"""Validated configuration of the AMB pump environments (the ``gym.make`` kwargs)."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from amb_env.channels import FAULT_STATES
from amb_env.envs.costs import CostConfig
from amb_env.model.rigs import RIGS
from amb_env.model.variants import SEVERITY_GRID, SPEED_GRID_RPM

FAULTS = FAULT_STATES[1:]
FEATURES = ("multi_model", "transfer_factor", "raw")
#: The paper's periodic multi-model bank needs a test signal periodic in the block.
TEST_SIGNALS = ("multisine",)


def _bad(name: str, value: object, allowed: str) -> ValueError:
    return ValueError(f"{name} = {value!r}: {allowed}")


def _range(name: str, value: object, lo: float, hi: float) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in value)  # type: ignore[attr-defined]  # not iterable: TypeError below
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
    blas_threads: int | None = 1
    malloc_tuning: bool = True

    def __post_init__(self) -> None:
        self._check_scenario()
        self._check_signals()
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
