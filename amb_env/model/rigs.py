"""The paper's two test rigs as parameter sets (its Table 1, plus estimates).

Every value is either from the paper (Table 1, the bending frequencies) or an estimate;
``docs/physics_parameters.md`` gives the source or the reasoning of each. Shaft and disk tables come from the
calibrated geometry files (see :mod:`amb_env.model.calibration`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache

from amb_env.model.calibration import load_geometry
from amb_env.model.components import (
    ActuatorLimits,
    AmplifierParams,
    BearingParams,
    ControllerParams,
    HousingParams,
    PIDParams,
    SensorParams,
)
from amb_env.model.joint import HubJointParams
from amb_env.model.rotor import Disk, ShaftElement
from amb_env.model.seal import SealParams

RIGS = ("A", "B")
#: Water temperature the seal's fluid constants (rho = 998 kg/m^3, nu = 1e-6 m^2/s) hold at [degC].
REFERENCE_TEMPERATURE_C = 20.0


@dataclass(frozen=True, repr=False)
class OperatingPoint:
    """Pump operating point: shaft speed [rpm], volume flow [m^3/h], water temperature [degC].

    ``temperature_c`` (10..60 degC for the rigs' water) enters the seal's density and
    viscosity and the impeller's added mass (:mod:`amb_env.model.water`); at
    :data:`REFERENCE_TEMPERATURE_C` the model is exactly the one without temperature, and
    the ``repr`` (hence every cache key) leaves the field out.
    """

    speed_rpm: float
    flow_m3h: float
    temperature_c: float = REFERENCE_TEMPERATURE_C

    def __post_init__(self) -> None:
        if not 0 <= self.speed_rpm <= 6000:
            raise ValueError(f"OperatingPoint.speed_rpm = {self.speed_rpm!r}: must be in [0, 6000]")
        if not self.flow_m3h >= 0:
            raise ValueError(f"OperatingPoint.flow_m3h = {self.flow_m3h!r}: must be >= 0")
        if not 0 <= self.temperature_c <= 100:
            raise ValueError(f"OperatingPoint.temperature_c = {self.temperature_c!r}: must be in [0, 100] degC "
                             "(liquid water)")

    def __repr__(self) -> str:
        extra = "" if self.temperature_c == REFERENCE_TEMPERATURE_C else f", temperature_c={self.temperature_c!r}"
        return f"OperatingPoint(speed_rpm={self.speed_rpm!r}, flow_m3h={self.flow_m3h!r}{extra})"


@dataclass(frozen=True)
class RigParams:
    """Everything needed to build one rig's closed-loop model.

    Parameters
    ----------
    name : str
        ``"A"`` or ``"B"``.
    elements, disks : tuple
        Shaft element and rigid-disk tables (SI units, 0-based nodes).
    nodes : tuple of (str, int)
        Named nodes: bearing1/2, sensor1/2, impeller, nut, seal, axial.
    bearing1, bearing2 : BearingParams
        Radial bearings of plane 1 and 2.
    amplifier, sensor, housing, seal, controller
        Component parameter sets.
    fluid_added_mass : float
        Liquid entrained by the impeller, moving with it [kg] (vanishes on dry run).
    shaft_damping : float
        Modal damping ratio of the first bending mode from stiffness-proportional
        material damping [-].
    joint : HubJointParams
        The impeller hub's joint on the shaft seat (:mod:`amb_env.model.joint`; its
        preload falls with a loose shaft nut).
    gyroscopic : bool
        Include the speed-dependent gyroscopic terms.
    gyro_speed_rpm : float or None
        Speed the gyroscopic terms are evaluated at [rpm]; ``None``: the operating
        point's (a separate field so that the effect catalog can fit it).
    nominal : OperatingPoint
        Nominal speed and flow (Table 1).
    head_nominal_m : float
        Pump head at the nominal point [m] (Table 1).
    radial_force_n : float
        Radial bearing force of Table 1 [N].
    actuator : ActuatorLimits
        Coil current and amplifier voltage limits of every axis (checked on every
        simulated block, :mod:`amb_env.sim.limits`; they do not enter the linear model).
    blade_count : int
        Impeller blades ``z`` [-]: the blade-pass line at ``z n``. An estimate (the paper
        gives none): 5 for rig A, 7 for rig B, within the 5-7 that Gülich, *Centrifugal
        Pumps* (3rd ed. 2014, sec. 7.2), gives for specific speeds ``n_q`` of 10-50
        (rig A ``n_q`` = 18, rig B 20).
    """

    name: str
    elements: tuple[ShaftElement, ...]
    disks: tuple[Disk, ...]
    nodes: tuple[tuple[str, int], ...]
    bearing1: BearingParams
    bearing2: BearingParams
    amplifier: AmplifierParams
    sensor: SensorParams
    housing: HousingParams
    seal: SealParams
    controller: ControllerParams
    fluid_added_mass: float
    nominal: OperatingPoint
    head_nominal_m: float
    radial_force_n: float
    joint: HubJointParams
    shaft_damping: float = 0.005
    gyroscopic: bool = True
    gyro_speed_rpm: float | None = None
    actuator: ActuatorLimits = field(default_factory=ActuatorLimits)
    blade_count: int = 5
    extra: tuple = field(default=())  # user-defined effects: tuple of (name, params) pairs

    def node(self, name: str) -> int:
        """0-based index of a named node (``"bearing1"``, ``"impeller"``, ...)."""
        return dict(self.nodes)[name]

    @property
    def n_nodes(self) -> int:
        return len(self.elements) + 1

    def head_m(self, op: OperatingPoint) -> float:
        """Pump head at an operating point: affinity laws on a parabolic pump curve [m].

        ``H = H_n ((n / n_n)^2 1.25 - 0.25 (Q / Q_n)^2)``; ``H = H_n`` at the nominal point.
        """
        nr = op.speed_rpm / self.nominal.speed_rpm
        qr = op.flow_m3h / self.nominal.flow_m3h
        return self.head_nominal_m * (1.25 * nr**2 - 0.25 * qr**2)


#: The impeller hub joints (estimates; reasoning in ``docs/physics_parameters.md``, section
#: 12a): clamped, a joint as stiff as the shaft (modes above 25 kHz); loose, the hub on its fit;
#: an ISO 286 H7/g6 clearance fit on the 45 mm (A) and 42.6 mm (B) seat.
HUB_JOINTS = {
    "A": HubJointParams(clamped_radial_stiffness=1e12, clamped_tilt_stiffness=1e9, loose_radial_stiffness=3e8,
                        loose_tilt_stiffness=3e5, loose_loss_factor=0.1, fit_clearance=30e-6),
    "B": HubJointParams(clamped_radial_stiffness=1e12, clamped_tilt_stiffness=1e9, loose_radial_stiffness=3e9,
                        loose_tilt_stiffness=5e6, loose_loss_factor=0.1, fit_clearance=30e-6),
}


@cache
def rig(name: str) -> RigParams:
    """The as-built parameter set of rig ``"A"`` or ``"B"``."""
    if name not in RIGS:
        raise ValueError(f"rig = {name!r}: unknown rig; allowed values are {RIGS}")
    elements, disks, nodes = load_geometry(name)
    node_items = tuple(sorted(nodes.items()))
    if name == "A":
        bearing = BearingParams(g0=0.5e-3, i0=3.5, turns=120, pole_area=9.77e-4)
        ctrl = ControllerParams(
            # tuned with scripts/tune_controller.py --rig A (min. peak sensitivity)
            # then hand-adjusted (Ti 0.05 -> 0.1 s) to take the 35 Hz peak below zone A's limit
            plane1=PIDParams(kp=9.5e3, Ti=0.1, Td=1.55e-3, N=12.0, f_lp_hz=3000.0),
            plane2=PIDParams(kp=9.88e3, Ti=0.1, Td=1.6e-3, N=12.0, f_lp_hz=3000.0),
        )
        return RigParams(
            name="A", elements=elements, disks=disks, nodes=node_items, bearing1=bearing,
            bearing2=bearing, amplifier=AmplifierParams(), sensor=SensorParams(),
            housing=HousingParams(f0_hz=180.0, damping=0.03, modal_mass=15.0, plane=1),
            seal=SealParams(radius=0.040, length=0.020, clearance=0.20e-3),
            controller=ctrl, fluid_added_mass=0.4, nominal=OperatingPoint(2500.0, 18.0),
            head_nominal_m=21.0, radial_force_n=800.0, joint=HUB_JOINTS["A"],
            # estimates (docs/physics_parameters.md sec. 4): i_max = 2 i0; L = mu0 N^2 A / (2 g0)
            actuator=ActuatorLimits(i_max=7.0, resistance=0.25, inductance=17.7e-3, u_max=150.0),
        )
    bearing = BearingParams(g0=0.6e-3, i0=4.0, turns=110, pole_area=1.6e-3)
    ctrl = ControllerParams(
        # tuned with scripts/tune_controller.py --rig B (min. peak sensitivity)
        plane1=PIDParams(kp=9.4e3, Ti=0.05, Td=1.86e-3, N=20.0, f_lp_hz=3000.0),
        plane2=PIDParams(kp=9.9e3, Ti=0.05, Td=1.77e-3, N=20.0, f_lp_hz=3000.0),
    )
    return RigParams(
        name="B", elements=elements, disks=disks, nodes=node_items, bearing1=bearing,
        bearing2=bearing, amplifier=AmplifierParams(), sensor=SensorParams(),
        housing=HousingParams(f0_hz=420.0, damping=0.03, modal_mass=60.0, plane=1),
        seal=SealParams(radius=0.075, length=0.030, clearance=0.30e-3),
        controller=ctrl, fluid_added_mass=1.2, nominal=OperatingPoint(2500.0, 105.0),
        head_nominal_m=59.0, radial_force_n=1000.0, joint=HUB_JOINTS["B"], blade_count=7,
        actuator=ActuatorLimits(i_max=8.0, resistance=0.25, inductance=20.3e-3, u_max=150.0),
    )
