"""Transfer strategies: how a detector set for one pump unit is produced.

A strategy declares what it may use of the evaluation unit (:attr:`Strategy.uses`):

* ``"nothing"``: ``commission`` receives neither the unit nor a record of it;
* ``"commissioning_record"``: it receives the unit's healthy commissioning record
  (:mod:`agents.transfer.worlds`), nothing else of the unit;
* ``"truth"``: it receives ``unit_env_factory``, the environment kwargs of the true unit
  (plant, and detectors built on it): the oracle's upper bound.

The runner (:mod:`agents.transfer.run`) hands each strategy exactly that, once per unit,
and logs every episode set it rolls out (:attr:`agents.transfer.worlds.TransferContext.audit`).
Unit-independent work (training over the fleet) happens once in :meth:`Strategy.prepare`.

Built-in strategies (:data:`STRATEGIES`):

``nominal``
    The bank and every detector built and trained on the nominal model (today's practice).
``fleet_randomized``
    The paper's bank on the nominal model; ``nearest_mean``, ``ci_transfer_factor`` and
    ``supervised`` trained over the training split of the fleet (domain randomisation).
``baseline_normalized``
    As ``fleet_randomized``, but on features re-centred on each unit's own healthy
    commissioning record (:mod:`agents.transfer.recentre`); ``supervised`` also sees the
    centre, so it learns how the fault clusters move with the unit.
``oracle``
    The bank built on the true unit (``model=<unit file>``), every detector trained on
    episodes of the true unit.

``calibrated_twin`` (calibration workflow -> twin -> bank and classifiers on the twin) is
reserved: it needs ``amb_env.discrepancy.calibrate`` (issue 18). It will be a
``"commissioning_record"`` strategy whose :class:`DetectorSet` names the twin's model
file. Users add strategies with :func:`register_strategy`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from agents import Agent, SupervisedClassifier, fit_baselines
from agents.episodes import flat_blocks, get_env
from agents.supervised import episode_ids
from agents.transfer.recentre import CENTRE_KEY, KEYS, Recentred, recentre_blocks, unit_centre
from agents.transfer.worlds import TRAIN_WORLD, TransferContext

#: Detectors of the strategies trained on one plant (the bank's ``minimum_residual`` needs no training).
PLANT_DETECTORS = ("minimum_residual", "nearest_mean", "ci_transfer_factor", "supervised")
#: Detectors of the fleet-trained strategies.
FLEET_DETECTORS = ("nearest_mean", "ci_transfer_factor", "supervised")
#: The detector each strategy's headline numbers (gap closed, README table) refer to, fixed in advance.
HEADLINE = "supervised"
USES = ("nothing", "commissioning_record", "truth")


@dataclass
class DetectorSet:
    """The detectors a strategy produced for one unit.

    Attributes
    ----------
    detectors : dict
        Name -> fitted :class:`~agents.base.Agent`.
    model : str or None
        The model file the detectors' features are computed on (env kwarg ``model``);
        ``None``: the nominal model.
    """

    detectors: dict[str, Agent]
    model: str | None = None


UnitEnvFactory = Callable[[dict[str, Any]], dict[str, Any]]


class Strategy:
    """Base of the transfer strategies (see the module docstring)."""

    name: ClassVar[str] = ""
    uses: ClassVar[str] = "nothing"

    def prepare(self, ctx: TransferContext) -> None:
        """Unit-independent work (trained once per benchmark run)."""

    def commission(self, unit_env_factory: UnitEnvFactory | None, commissioning_record: dict | None,
                   ctx: TransferContext) -> DetectorSet:
        """The detector set for one unit.

        Parameters
        ----------
        unit_env_factory : callable or None
            ``"truth"`` strategies only: ``factory(world) -> env kwargs`` of the true unit
            with its detectors built on it.
        commissioning_record : dict or None
            ``"commissioning_record"`` strategies only: the stacked healthy record.
        ctx : TransferContext
        """
        raise NotImplementedError


def _fit(ctx: TransferContext, env_kw: dict[str, Any], train: dict[str, np.ndarray],
         names: tuple[str, ...]) -> dict[str, Agent]:
    obs, truth = flat_blocks(train)
    return fit_baselines(get_env(env_kw).observation_space, obs, truth, seed=ctx.seed, names=names)


class Nominal(Strategy):
    name, uses = "nominal", "nothing"

    def prepare(self, ctx: TransferContext) -> None:
        kw = ctx.env(TRAIN_WORLD)
        self.set = DetectorSet(_fit(ctx, kw, ctx.train_set(kw, self.name), PLANT_DETECTORS))

    def commission(self, unit_env_factory, commissioning_record, ctx) -> DetectorSet:
        return self.set


def fleet_training(ctx: TransferContext) -> dict[str, np.ndarray]:
    """Training episodes over the fleet's training split (nominal bank), rolled out once."""
    if "fleet_train" not in ctx.cache:
        kw = ctx.env(TRAIN_WORLD, "random")
        ctx.cache["fleet_train"] = ctx.train_set(kw, "fleet", fleet=True)
    return ctx.cache["fleet_train"]


class FleetRandomized(Strategy):
    name, uses = "fleet_randomized", "nothing"

    def prepare(self, ctx: TransferContext) -> None:
        kw = ctx.env(TRAIN_WORLD, "random")
        self.set = DetectorSet(_fit(ctx, kw, fleet_training(ctx), FLEET_DETECTORS))

    def commission(self, unit_env_factory, commissioning_record, ctx) -> DetectorSet:
        return self.set


class BaselineNormalized(Strategy):
    name, uses = "baseline_normalized", "commissioning_record"

    def prepare(self, ctx: TransferContext) -> None:
        train = fleet_training(ctx)
        centres = [unit_centre(ctx.commissioning_record(u, u, self.name)) for u in ctx.fleet_units]
        E, T = train["state"].shape
        owner = np.repeat((np.arange(E) // 4) % len(ctx.fleet_units), T)  # see TransferContext.train_set
        obs, truth = flat_blocks(train)
        x = recentre_blocks(obs, centres, owner)
        sig = get_env(ctx.env(TRAIN_WORLD, "random")).observation_space
        fitted = fit_baselines(sig, {k: x[k] for k in KEYS}, truth, seed=ctx.seed,
                               names=("nearest_mean", "ci_transfer_factor"))
        sup = SupervisedClassifier("supervised", sig, keys=(*KEYS, CENTRE_KEY), seed=ctx.seed)
        fitted["supervised"] = sup.fit(x, truth["state"], groups=episode_ids(truth["time_s"]))
        self.inner = {n: fitted[n] for n in FLEET_DETECTORS}

    def commission(self, unit_env_factory, commissioning_record, ctx) -> DetectorSet:
        if commissioning_record is None:
            raise ValueError(f"strategy {self.name!r} needs the unit's commissioning record")
        centre = unit_centre(commissioning_record)
        return DetectorSet({n: Recentred(a, centre) for n, a in self.inner.items()})


class Oracle(Strategy):
    name, uses = "oracle", "truth"

    def commission(self, unit_env_factory, commissioning_record, ctx) -> DetectorSet:
        if unit_env_factory is None:
            raise ValueError(f"strategy {self.name!r} needs the true unit (unit_env_factory)")
        kw = unit_env_factory(TRAIN_WORLD)
        get_env(kw)  # the bank on the true unit, built here once (then read from the disk cache by the workers)
        return DetectorSet(_fit(ctx, kw, ctx.train_set(kw, self.name), PLANT_DETECTORS), model=kw["model"])


STRATEGIES: dict[str, type[Strategy]] = {c.name: c for c in (Nominal, FleetRandomized, BaselineNormalized, Oracle)}
DEFAULT_STRATEGIES = ("nominal", "fleet_randomized", "baseline_normalized", "oracle")
#: Reserved names and why they cannot run yet.
PLANNED = {"calibrated_twin": "needs amb_env.discrepancy.calibrate (issue 18), which this version does not have; "
                              "choose from the available strategies"}


def register_strategy(cls: type[Strategy], *, overwrite: bool = False) -> type[Strategy]:
    """Add a strategy class (its ``name`` and ``uses`` set) to :data:`STRATEGIES`."""
    if not cls.name or cls.uses not in USES:
        raise ValueError(f"strategy {cls.__name__}: needs a name and uses in {USES} (got {cls.name!r}, {cls.uses!r})")
    if (cls.name in STRATEGIES or cls.name in PLANNED) and not overwrite:
        raise ValueError(f"strategy {cls.name!r} already exists; pass overwrite=True to replace it")
    STRATEGIES[cls.name] = cls
    PLANNED.pop(cls.name, None)
    return cls


def check_strategies(names: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """The names, checked: each registered (``nominal`` and ``oracle`` are needed for the gap closed).

    Raises
    ------
    ValueError
        A reserved (``calibrated_twin``) or unknown name, a repeated one, or no nominal/oracle.
    """
    for n in names:
        if n in PLANNED and n not in STRATEGIES:
            raise ValueError(f"strategy {n!r} {PLANNED[n]}: {tuple(STRATEGIES)}")
        if n not in STRATEGIES:
            raise ValueError(f"strategy {n!r}: unknown; allowed values are {tuple(STRATEGIES)}")
    if len(set(names)) != len(names):
        raise ValueError(f"strategies {list(names)}: each at most once")
    for need in ("nominal", "oracle"):
        if need not in names:
            raise ValueError(f"strategies {list(names)}: {need!r} is needed (gap_closed = (strategy - nominal) / "
                             "(oracle - nominal)); add it")
    return tuple(names)
