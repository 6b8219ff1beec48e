"""Density and viscosity of liquid water at atmospheric pressure, 0..100 degC.

* Density: Kell's formula (G. S. Kell, *J. Chem. Eng. Data* 20(1), 1975, 97-105, eq. 16,
  ITS-68 temperatures), within 0.01 % of IAPWS-95 at 0.1 MPa over 0..100 degC.
* Dynamic viscosity: the Vogel equation ``mu = A exp(B / (T - C))`` with the common
  water fit ``A = 0.02939 mPa s``, ``B = 507.88 K``, ``C = 149.3 K`` (Viswanath & Natarajan,
  *Data Book on the Viscosity of Liquids*, 1989), within 0.4 % of the IAPWS 2008
  formulation over 10..60 degC (checked in ``tests/test_fleet.py`` against IAPWS tables).

The model's seal carries its own fluid constants (``SealParams.rho = 998``,
``nu = 1e-6``: water at the reference temperature, rounded). A changed water
temperature scales them by the *ratios* :func:`water_ratios` of these correlations to
their values at :data:`~amb_env.model.rigs.REFERENCE_TEMPERATURE_C`, so the model at the
reference temperature is exactly today's and the temperature trend is the correlation's.
"""

from __future__ import annotations

import math
from functools import lru_cache

#: Temperatures the correlations are used for [degC] (the pumps' operating range).
T_MIN_C, T_MAX_C = 0.0, 100.0
_KELL_NUM = (999.83952, 16.945176, -7.9870401e-3, -46.170461e-6, 105.56302e-9, -280.54253e-12)
_KELL_DEN = 16.879850e-3
_VOGEL_A, _VOGEL_B, _VOGEL_C = 0.02939e-3, 507.88, 149.3  # [Pa s], [K], [K]


def _check(temperature_c: float) -> float:
    t = float(temperature_c)
    if not (math.isfinite(t) and T_MIN_C <= t <= T_MAX_C):
        raise ValueError(f"temperature_c = {temperature_c!r} degC: must be within [{T_MIN_C}, {T_MAX_C}] "
                         "(liquid water at atmospheric pressure)")
    return t


def density(temperature_c: float) -> float:
    """Density of water [kg/m^3] at ``temperature_c`` [degC] (Kell 1975)."""
    t = _check(temperature_c)
    num = sum(c * t**k for k, c in enumerate(_KELL_NUM))
    return num / (1.0 + _KELL_DEN * t)


def dynamic_viscosity(temperature_c: float) -> float:
    """Dynamic viscosity of water [Pa s] at ``temperature_c`` [degC] (Vogel equation)."""
    t = _check(temperature_c) + 273.15
    return _VOGEL_A * math.exp(_VOGEL_B / (t - _VOGEL_C))


def kinematic_viscosity(temperature_c: float) -> float:
    """Kinematic viscosity of water [m^2/s] at ``temperature_c`` [degC]."""
    return dynamic_viscosity(temperature_c) / density(temperature_c)


def water_ratios(temperature_c: float, reference_c: float = 20.0) -> tuple[float, float]:
    """``(rho(T) / rho(T_ref), nu(T) / nu(T_ref))`` [-]; exactly ``(1.0, 1.0)`` at the reference.

    Memoised per temperature pair: a fleet world asks for its few grid temperatures once per
    episode and seal evaluation.
    """
    return _water_ratios(float(temperature_c), float(reference_c))


@lru_cache(maxsize=1024)
def _water_ratios(temperature_c: float, reference_c: float) -> tuple[float, float]:
    if float(temperature_c) == float(reference_c):
        return 1.0, 1.0
    return (density(temperature_c) / density(reference_c),
            kinematic_viscosity(temperature_c) / kinematic_viscosity(reference_c))
