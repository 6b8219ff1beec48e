"""The plant of an episode outside the ideal world: a fleet unit at an operating point.

``AMBPump-v1`` runs every episode on a :class:`World`: a pump unit of the rig's fleet
(:mod:`amb_env.model.fleet`) at a speed, flow and water temperature drawn from the
episode's own generator. :class:`Fleet` resolves the ``unit`` kwarg and draws the world;
:class:`VariantCache` builds the plant variants an episode needs (reference plus its
fault at its severity levels) when it starts, adds them to the batch's
:class:`~amb_env.sim.simulator.BlockSimulator` and keeps at most ``capacity`` of them,
reusing the slot of the least recently used variant no running episode needs. Models
also stay in :func:`~amb_env.model.build.build_model`'s memory and disk caches, so a
variant built once loads in milliseconds in a later process.

**Cost.** Every unit x speed x flow x temperature is its own plant. An episode needs
about 2.9 variants on average (the reference; a fault level, or a ramp's levels), each
about 65 ms to build cold (direct assembly), about 10 ms from the disk cache (about
120 kB each), nothing from memory. The default world (8 units x 5 speeds x 9 flows x 6
temperatures = 2160 worlds) rarely repeats a variant, so a vector env that resets 32
episodes every 60 steps spends most of its time in builds until the disk cache is warm;
a small world (fewer units, one flow, one temperature) runs at the ideal world's speed
once its variants are in memory. ``scripts/ab_env.py --compare-ideal`` measures it.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from amb_env.envs.config import EnvConfig, flow_grid_m3h
from amb_env.model.build import build_model
from amb_env.model.closed_loop import UnstableLoopError
from amb_env.model.faults import apply_fault
from amb_env.model.fleet import load_unit, unit, unit_ids
from amb_env.model.modal import DiscreteModalModel
from amb_env.model.op_sensitivity import PiecewiseSensitivity, variant_sensitivity
from amb_env.model.plant import impeller_coefficients
from amb_env.model.rigs import OperatingPoint, RigParams
from amb_env.model.tolerances import UnitDisturbances
from amb_env.model.variants import REFERENCE, VariantKey, grid_keys
from amb_env.sim.disturbances import DisturbanceConfig

#: unit id reported for the nominal model (``unit=None``)
NOMINAL_UNIT_ID = 0


@dataclass(frozen=True)
class World:
    """The plant an episode runs on.

    Attributes
    ----------
    unit_key : tuple
        ``("nominal",)``, ``("id", unit_id)`` or ``("file", path)``: identifies the
        parameter set.
    unit_id : int
        The unit's id (0 for the nominal model; a file unit's own id).
    op : OperatingPoint
        Speed [rpm], flow [m^3/h] and water temperature [degC].
    """

    unit_key: tuple
    unit_id: int
    op: OperatingPoint


@dataclass(frozen=True)
class Plant:
    """Parameters and unit disturbances of one unit."""

    params: RigParams
    disturbances: UnitDisturbances
    unit_id: int


class Fleet:
    """Resolves the ``unit`` kwarg and draws each episode's :class:`World`.

    Parameters
    ----------
    cfg : EnvConfig
        The configuration (``unit``, ``fleet_split``, ``fleet_size``, ``tolerance_scale``,
        ``flow_range_rel``, ``temperature_range_c``).
    params : RigParams
        The plant of ``unit=None``: the nominal rig, or the augmented model (``model``).
    """

    def __init__(self, cfg: EnvConfig, params: RigParams) -> None:
        self.cfg, self.nominal = cfg, params
        self.q_nominal = params.nominal.flow_m3h
        self.flows_m3h = flow_grid_m3h(self.q_nominal, cfg.flows_rel)
        self.ids = tuple(unit_ids(cfg.fleet_split, cfg.fleet_size)) if cfg.unit == "random" else ()
        self._plants: dict[tuple, Plant] = {("nominal",): Plant(params, UnitDisturbances(), NOMINAL_UNIT_ID)}
        self._dist: dict[tuple, tuple[DisturbanceConfig, DisturbanceConfig]] = {}  # see disturbances()
        if cfg.unit != "random":
            self.unit_key(cfg.unit)  # a unit file is read (and its rig checked) now

    def unit_key(self, value: object) -> tuple:
        """Unit key of a unit kwarg or reset option (loads a file unit once; refuses a unit of
        another rig)."""
        if value is None:
            return ("nominal",)
        if isinstance(value, int | np.integer) and not isinstance(value, bool) and value >= 0:
            key: tuple = ("id", int(value))
            if key not in self._plants:
                u = unit(self.cfg.rig, int(value), self.cfg.tolerance_scale)
                self._plants[key] = Plant(u.params, u.disturbances, u.unit_id)
            return key
        if isinstance(value, str | os.PathLike) and value != "random":
            key = ("file", str(Path(value)))
            if key not in self._plants:
                if not Path(value).is_file():
                    raise ValueError(f"unit = {value!r}: no such file; pass a unit JSON written by Unit.save, "
                                     "an id >= 0, 'random' or None")
                u = load_unit(value)
                if u.rig != self.cfg.rig:
                    raise ValueError(f"unit = {value!r} is a unit of rig {u.rig!r}, but rig = {self.cfg.rig!r}; "
                                     f"pass rig={u.rig!r}")
                self._plants[key] = Plant(u.params, u.disturbances, u.unit_id)
            return key
        raise ValueError(f"unit = {value!r}: must be None (the nominal model), a unit id >= 0, or the path of a "
                         "unit JSON from Unit.save")

    def plant(self, world: World) -> Plant:
        """The parameters and unit disturbances of ``world``'s unit."""
        return self._plants[world.unit_key]

    def draw(self, rng: np.random.Generator, speed_rpm: float, options: dict) -> World:
        """Draw (or force, through ``options``) the world.

        ``options``: world keys (:data:`~amb_env.envs.config.WORLD_OPTIONS`) as checked and
        put on the grid by :meth:`EnvConfig.check_options`. Draw order: unit (only when
        ``unit="random"``), flow, temperature; the draws are made whatever is forced.
        """
        cfg = self.cfg
        key = self.unit_key(self.ids[int(rng.integers(len(self.ids)))] if self.ids else cfg.unit)
        flow = self.flows_m3h[int(rng.integers(len(self.flows_m3h)))]
        temp = cfg.temperatures_c[int(rng.integers(len(cfg.temperatures_c)))]
        if "unit" in options:
            key = self.unit_key(options["unit"])
        flow = options.get("flow_m3h", flow)
        temp = options.get("temperature_c", temp)
        return World(key, self._plants[key].unit_id, OperatingPoint(speed_rpm, flow, temp))

    def disturbances(self, world: World, base: DisturbanceConfig, noise_scale: float) -> DisturbanceConfig:
        """``base`` with the unit's unbalance and runout (the runout scaled by ``noise_scale``
        like the nominal one), and its sensor noise. Memoised per unit and scale (the configs
        are frozen; the base is held, so that its id is not reused while cached)."""
        key = (world.unit_key, id(base), noise_scale)
        got = self._dist.get(key)
        if got is not None and got[0] is base:
            return got[1]
        plant = self.plant(world)
        ud = plant.disturbances
        runout = plant.params.sensor.runout if ud.runout_m is None else ud.runout_m
        out = replace(ud.config(base), runout_m=runout * noise_scale,
                      noise_rms_m=plant.params.sensor.noise_rms * noise_scale)
        self._dist[key] = (base, out)
        return out


_THETA: dict[tuple, np.ndarray] = {}  # (id(unit), seal, added mass, op) -> impeller coefficients
_FAULTED: dict[tuple, RigParams] = {}  # (id(unit), state, severity) -> the faulted parameters
_ALIVE: dict[int, RigParams] = {}  # the units behind the ids, so that no id is reused while cached
_SENS: dict[tuple, PiecewiseSensitivity] = {}  # (id(unit), state, severity, speed) -> its first-order pieces


def _theta(plant: RigParams, state: str, severity: float, op: OperatingPoint) -> np.ndarray:
    """Impeller coefficients of the faulted unit at ``op``, memoised.

    The faulted parameters are kept per unit identity, state and severity (hashing a
    RigParams costs more than the coefficients; the memo holds the unit, so an id is never
    reused while cached), the coefficients per unit, seal, added mass and operating point:
    the variants that leave the seal and the impeller's fluid alone (reference, loose_nut)
    share them. :func:`prepare_fleet` fills it for the world's grid.
    """
    fkey = (id(plant), state, severity)
    params = _FAULTED.get(fkey)
    if params is None:
        if len(_THETA) > 500_000:
            _THETA.clear()
            _FAULTED.clear()
            _SENS.clear()
            _ALIVE.clear()
        params = _FAULTED[fkey] = apply_fault(plant, state, severity) if state != "reference" else plant
        _ALIVE[id(plant)] = plant
    key = (id(plant), params.seal, params.fluid_added_mass, op.speed_rpm, op.flow_m3h, op.temperature_c)
    got = _THETA.get(key)
    if got is None:
        got = _THETA[key] = impeller_coefficients(params, op)
    return got


def variant_model(plant: RigParams, key: VariantKey, op: OperatingPoint,
                  first_order: bool = True) -> DiscreteModalModel:
    """The model of variant ``key`` of unit ``plant`` at ``op``.

    With ``first_order`` (the fleet world's default) it comes from the variant's
    first-order operating-point models at ``op``'s speed
    (:func:`~amb_env.model.op_sensitivity.variant_sensitivity`: exact builds and their
    derivatives per unit, variant, speed and part of the operating box, then microseconds
    per flow and temperature); otherwise, where a part's first order failed its check at the
    part's corners even after refinement (``exact_only``), or where a first-order pole would
    leave the unit circle, it is built exactly (:func:`~amb_env.model.build.build_model`,
    60-90 ms).
    """
    state, sev = key
    sev = sev if state != "reference" else 1.0
    if first_order:
        skey = (id(plant), state, sev, op.speed_rpm)
        pw = _SENS.get(skey) if _ALIVE.get(id(plant)) is plant else None
        if pw is None:  # (the memo saves hashing the unit's parameters, as in _theta)
            pw = _SENS[skey] = variant_sensitivity(plant, state, sev, op.speed_rpm)
            _ALIVE[id(plant)] = plant
        sens = pw.piece(op.flow_m3h / plant.nominal.flow_m3h, op.temperature_c)
        if not sens.exact_only:
            theta = _theta(plant, state, sev, op)
            meta = dict(flow_m3h=op.flow_m3h, temperature_c=op.temperature_c, operating_model="first_order")
            try:
                return sens.at(theta, meta)
            except ValueError:
                pass  # a first-order pole on the unit circle: build it exactly
    return build_model(plant, state, sev, speed_rpm=op.speed_rpm, flow_m3h=op.flow_m3h,
                       temperature_c=op.temperature_c)


class VariantCache:
    """Plant variants of fleet worlds in a simulator, built on demand (bounded LRU).

    Parameters
    ----------
    add : callable
        ``add(models, slots) -> indices``: put full-input models into the batch (its
        simulator and model list); ``slots`` None appends, else overwrites those indices.
    capacity : int
        Most variants kept; beyond it the least recently used one that no running
        episode needs is replaced.
    first_order : bool
        Models away from the nominal flow and reference temperature from
        :func:`variant_model`'s first-order path (default) instead of exact builds.
    """

    def __init__(self, add: Callable[[list[DiscreteModalModel], list[int] | None], np.ndarray],
                 capacity: int, first_order: bool = True) -> None:
        self._add, self.capacity, self.first_order = add, int(capacity), bool(first_order)
        self._slots: OrderedDict[tuple, int] = OrderedDict()  # (world, key) -> index, oldest first
        self.builds = 0  # variants built (or loaded from the disk cache) so far
        self.hits = 0  # variants found in memory

    @staticmethod
    def _key(world: World, key: VariantKey) -> tuple:
        # flat tuple of primitives: hashing the nested frozen dataclasses costs more than a model
        op = world.op
        return (*world.unit_key, op.speed_rpm, op.flow_m3h, op.temperature_c, *key)

    def register(self, world: World, key: VariantKey, index: int) -> None:
        """Record an existing variant (e.g. the simulator's first one)."""
        self._slots[self._key(world, key)] = int(index)

    @staticmethod
    def _build(world: World, plant: RigParams, key: VariantKey, first_order: bool) -> DiscreteModalModel:
        """One variant (:func:`variant_model`); an unstable loop names the unit, the fault and the
        operating point."""
        try:
            return variant_model(plant, key, world.op, first_order)
        except UnstableLoopError as e:
            raise UnstableLoopError(f"unit {world.unit_id} with {key[0]} at severity {key[1]:g}, {world.op}: {e}") \
                from None

    def indices(self, world: World, plant: RigParams, keys: Iterable[VariantKey], busy: set[int]) -> list[int]:
        """Indices of ``keys`` at ``world``, building the missing ones; ``busy``: indices a
        running episode still needs (never replaced)."""
        wanted = [self._key(world, k) for k in keys]
        by_key = dict(zip(wanted, keys, strict=True))  # each once (a ramp's schedule repeats the reference)
        slots = self._slots
        missing = [wk for wk in by_key if wk not in slots]
        self.hits += len(by_key) - len(missing)
        for wk in by_key:
            if wk in slots:
                slots.move_to_end(wk)
        if missing:
            models = [self._build(world, plant, by_key[wk], self.first_order) for wk in missing]
            self.builds += len(models)
            keep = busy | {slots[wk] for wk in by_key if wk in slots}
            n_reuse = max(0, min(len(models), len(slots) + len(models) - self.capacity))
            victims: list[tuple] = []
            for wk, g in slots.items():  # oldest first; stop at the first n_reuse free ones
                if len(victims) >= n_reuse:
                    break
                if g not in keep:
                    victims.append((wk, g))
            reuse = [g for _, g in victims]
            for wk, _ in victims:
                del slots[wk]
            n_reuse = len(reuse)
            got = list(self._add(models[:n_reuse], reuse)) if reuse else []
            if n_reuse < len(models):
                got += list(self._add(models[n_reuse:], None))
            for wk, g in zip(missing, got, strict=True):
                slots[wk] = int(g)
        return [slots[wk] for wk in wanted]


def fleet_variant_keys(cfg: EnvConfig) -> list[VariantKey]:
    """Every variant an episode of ``cfg`` can need: the reference, and each fault of the menu
    at every grid level up to the largest drawable severity (ramps pass the levels below)."""
    states = ("reference", *cfg.episode_menu)
    top = max(cfg.severity_levels) + 1e-9
    return [k for k in grid_keys(states) if k == REFERENCE or k[1] <= top]


def prepare_fleet(cfg: EnvConfig, params: RigParams, progress: bool | None = None) -> int:
    """Build (or load from the disk cache) every first-order variant model ``cfg``'s world can draw.

    A fleet world builds its variants lazily, one exact model and its derivatives per unit,
    variant and speed (:func:`variant_model`); a long run reaches its steady state once all
    of them are in memory. This does that up front, with a progress bar: for the default
    world 8 units x 5 speeds x 31 variants = 1240 (0.4-1.2 s each cold on this 2-core
    machine, 10 ms each from the disk cache). ``params``: the plant of ``unit=None`` (the nominal or augmented
    model). Returns the number of variants. Nothing to do for ``operating_model="exact"``
    (every operating point is its own model) or outside a fleet world.
    """
    if not cfg.fleet or cfg.operating_model != "first_order":
        return 0
    from tqdm import tqdm

    fleet = Fleet(cfg, params)
    plants = [fleet._plants[fleet.unit_key(u)].params for u in (fleet.ids or (cfg.unit,))]
    jobs = [(p, k, s) for p in plants for s in cfg.speeds_rpm for k in fleet_variant_keys(cfg)]
    flows = flow_grid_m3h(params.nominal.flow_m3h, cfg.flows_rel)
    for p, (state, sev), speed in tqdm(jobs, desc=f"fleet variants rig {cfg.rig}", unit="variant",
                                       disable=progress is False, delay=0.5, leave=False):
        sev = sev if state != "reference" else 1.0
        _ = variant_sensitivity(p, state, sev, speed).pieces  # the whole tiling, not only the first box
        for q in flows:  # and the impeller coefficients of every grid operating point
            for t in cfg.temperatures_c:
                _theta(p, state, sev, OperatingPoint(speed, q, t))
    return len(jobs)
