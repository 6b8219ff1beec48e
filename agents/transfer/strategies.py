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
    ``supervised`` trained over the training split of the fleet (domain randomisation), plus
    any saved agent trained on the same split (:attr:`TransferContext.agents`, e.g. PPO from
    ``scripts/train_agent.py``; scored by the runner as extra rows, never the headline).
``baseline_normalized``
    As ``fleet_randomized``, but on features re-centred on each unit's own healthy
    commissioning record (:mod:`agents.transfer.recentre`); ``supervised`` also sees the
    centre, so it learns how the fault clusters move with the unit.
``oracle``
    The bank built on the true unit (``model=<unit file>``), every detector trained on
    episodes of the true unit.

``calibrated_twin``
    The calibration workflow on the unit's 20 s identification record -> twin -> the bank
    built on the twin and every detector trained on the twin's simulated episodes
    (:mod:`agents.transfer.twin`).

Each strategy's headline detector is chosen in :meth:`Strategy.prepare` /
:meth:`Strategy.commission`, before any evaluation episode exists, on held-out training
data only (:mod:`agents.transfer.select`). Users add strategies with :func:`register_strategy`.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from agents import Agent, SupervisedClassifier, fit_baselines
from agents.alarm_threshold import thresholded
from agents.episodes import flat_blocks, get_env
from agents.supervised import episode_ids
from agents.transfer.gated import gated
from agents.transfer.recentre import CENTRE_KEY, KEYS, Recentred, recentre_blocks, unit_centre
from agents.transfer.select import fit_and_choose, held_out, score, split_episodes, split_units, take
from agents.transfer.worlds import TRAIN_WORLD, TransferContext, fleet_owner

#: Detectors of the strategies trained on one plant (the bank's ``minimum_residual`` needs no training).
#: Every strategy also gets ``ci_gated_supervised`` (:mod:`agents.transfer.gated`) from two of them;
#: these strategies also ``supervised_np``: ``supervised`` with its alarm threshold set for a 1 %
#: false-alarm rate on healthy calibration episodes of the same plant (:mod:`agents.alarm_threshold`).
PLANT_DETECTORS = ("minimum_residual", "nearest_mean", "ci_transfer_factor", "supervised")
#: Detectors of the fleet-trained strategies.
FLEET_DETECTORS = ("nearest_mean", "ci_transfer_factor", "supervised")
#: Detectors of ``baseline_normalized`` (``supervised_recentred``: the re-centred features alone,
#: without the unit's centre as an input).
RECENTRED_DETECTORS = ("nearest_mean", "ci_transfer_factor", "supervised", "supervised_recentred")
USES = ("nothing", "commissioning_record", "truth")
#: Records a ``"commissioning_record"`` strategy may ask for (:attr:`Strategy.record`).
RECORDS = ("features", "identification")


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
    headline : str or None
        The detector chosen before evaluation (:mod:`agents.transfer.select`).
    info : dict
        JSON-able facts of the commissioning (held-out scores of the choice; the twin's named
        effects and gaps).
    """

    detectors: dict[str, Agent]
    model: str | None = None
    headline: str | None = None
    info: dict[str, Any] = field(default_factory=dict)

    def info_json(self) -> str:
        """:attr:`info` and :attr:`headline` as one JSON text (stored with the unit's results)."""
        return json.dumps({"headline": self.headline, **self.info}, sort_keys=True, default=float)


UnitEnvFactory = Callable[[dict[str, Any]], dict[str, Any]]


class Strategy:
    """Base of the transfer strategies (see the module docstring)."""

    name: ClassVar[str] = ""
    uses: ClassVar[str] = "nothing"
    #: ``"commissioning_record"`` strategies: the record they receive, ``"features"`` (the
    #: monitoring record's stacked features) or ``"identification"`` (a
    #: :class:`~agents.transfer.worlds.IdentificationRecord`).
    record: ClassVar[str] = "features"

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
         names: tuple[str, ...], calibration: dict[str, np.ndarray] | None = None) -> dict[str, Agent]:
    obs, truth = flat_blocks(train)
    dets = fit_baselines(get_env(env_kw).observation_space, obs, truth, seed=ctx.seed, names=names)
    return gated(dets if calibration is None else thresholded(dets, calibration))


def fit_plant(ctx: TransferContext, env_kw: dict[str, Any], train: dict[str, np.ndarray],
              calibration: dict[str, np.ndarray], model: str | None = None) -> DetectorSet:
    """:data:`PLANT_DETECTORS` trained on one plant's episodes, ``supervised_np``'s threshold set
    on that plant's healthy ``calibration`` episodes, the headline chosen on the last quarter of
    the training episodes (:func:`agents.transfer.select.split_episodes`), false alarms pooled
    with the calibration episodes (:func:`agents.transfer.select.score`)."""
    rows = split_episodes(train)
    dets, info = fit_and_choose(lambda r: _fit(ctx, env_kw, take(train, r), PLANT_DETECTORS, calibration),
                                lambda a: score(a, take(train, rows[1]), calibration), rows,
                                train["state"].shape[0])
    return DetectorSet(dets, model=model, headline=info.pop("headline"), info=info)


class Nominal(Strategy):
    name, uses = "nominal", "nothing"

    def prepare(self, ctx: TransferContext) -> None:
        kw = ctx.env(TRAIN_WORLD)
        self.set = fit_plant(ctx, kw, ctx.train_set(kw, self.name), ctx.calibration_set(kw, self.name))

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
        kw, train = ctx.env(TRAIN_WORLD, "random"), fleet_training(ctx)
        rows = split_units(fleet_owner(train, len(ctx.fleet_units)), len(ctx.fleet_units))
        dets, info = fit_and_choose(lambda r: _fit(ctx, kw, take(train, r), FLEET_DETECTORS),
                                    lambda a: score(a, take(train, rows[1])), rows, train["state"].shape[0])
        # Saved agents (ctx.agents) are scored by the runner (agents.transfer.run.agent_results), saved apart
        # from these detectors, so a rerun with other agents reuses this strategy's results.
        self.set = DetectorSet(dets, headline=info.pop("headline"), info=info)

    def commission(self, unit_env_factory, commissioning_record, ctx) -> DetectorSet:
        return self.set


class BaselineNormalized(Strategy):
    name, uses = "baseline_normalized", "commissioning_record"

    def prepare(self, ctx: TransferContext) -> None:
        train, n = fleet_training(ctx), len(ctx.fleet_units)
        self.centres = [unit_centre(ctx.commissioning_record(u, u, self.name)) for u in ctx.fleet_units]
        owner = fleet_owner(train, n)
        sig = get_env(ctx.env(TRAIN_WORLD, "random")).observation_space
        rows = split_units(owner, n)
        self.inner, info = fit_and_choose(lambda r: self._fit(sig, take(train, r), owner[r], ctx.seed),
                                          lambda a: self._holdout(a, take(train, rows[1]), owner[rows[1]]),
                                          rows, train["state"].shape[0])
        self.headline, self.info = info.pop("headline"), info

    def _fit(self, sig, train: dict[str, np.ndarray], owner: np.ndarray, seed: int) -> dict[str, Agent]:
        """:data:`RECENTRED_DETECTORS` on the episodes' features re-centred on their units' centres."""
        obs, truth = flat_blocks(train)
        x = recentre_blocks(obs, self.centres, np.repeat(owner, train["state"].shape[1]))
        fitted = fit_baselines(sig, {k: x[k] for k in KEYS}, truth, seed=seed,
                               names=("nearest_mean", "ci_transfer_factor"))
        groups = episode_ids(truth["time_s"])
        fitted["supervised"] = SupervisedClassifier("supervised", sig, keys=(*KEYS, CENTRE_KEY), seed=seed).fit(
            x, truth["state"], groups=groups)
        fitted["supervised_recentred"] = SupervisedClassifier("supervised_recentred", sig, keys=KEYS,
                                                              seed=seed).fit(x, truth["state"], groups=groups)
        return gated({n: fitted[n] for n in RECENTRED_DETECTORS})

    def _holdout(self, inner: dict[str, Agent], batch: dict[str, np.ndarray], owner: np.ndarray) -> dict:
        """Held-out scores: each held-out unit's episodes diagnosed with its own centre."""
        from agents.evaluation import predict_episodes

        out = {}
        for name, agent in inner.items():
            pred = np.empty(batch["state"].shape, np.int64)
            for u in np.unique(owner):
                rows = np.flatnonzero(owner == u)
                pred[rows] = predict_episodes(Recentred(agent, self.centres[u]), take(batch, rows))
            out[name] = held_out(pred, batch)
        return out

    def commission(self, unit_env_factory, commissioning_record, ctx) -> DetectorSet:
        if commissioning_record is None:
            raise ValueError(f"strategy {self.name!r} needs the unit's commissioning record")
        centre = unit_centre(commissioning_record)
        return DetectorSet({n: Recentred(a, centre) for n, a in self.inner.items()}, headline=self.headline,
                           info=dict(self.info))


class Oracle(Strategy):
    name, uses = "oracle", "truth"

    def commission(self, unit_env_factory, commissioning_record, ctx) -> DetectorSet:
        if unit_env_factory is None:
            raise ValueError(f"strategy {self.name!r} needs the true unit (unit_env_factory)")
        kw = unit_env_factory(TRAIN_WORLD)
        get_env(kw)  # the bank on the true unit, built here once (then read from the disk cache by the workers)
        return fit_plant(ctx, kw, ctx.train_set(kw, self.name), ctx.calibration_set(kw, self.name), model=kw["model"])


class CalibratedTwin(Strategy):
    name, uses, record = "calibrated_twin", "commissioning_record", "identification"

    def commission(self, unit_env_factory, commissioning_record, ctx) -> DetectorSet:
        from agents.transfer.twin import calibrate_unit, twin_env

        if commissioning_record is None or not hasattr(commissioning_record, "record"):
            raise ValueError(f"strategy {self.name!r} needs the unit's identification record "
                             f"(an IdentificationRecord), got {type(commissioning_record).__name__}")
        cal = calibrate_unit(commissioning_record.record, ctx.rig, commissioning_record.out_dir / "twin")
        kw = twin_env(ctx, cal["twin"])
        dset = fit_plant(ctx, kw, ctx.train_set(kw, self.name), ctx.calibration_set(kw, self.name), model=cal["twin"])
        dset.info.update(calibration=cal)
        return dset


STRATEGIES: dict[str, type[Strategy]] = {c.name: c for c in (Nominal, FleetRandomized, BaselineNormalized, Oracle,
                                                             CalibratedTwin)}
DEFAULT_STRATEGIES = ("nominal", "fleet_randomized", "baseline_normalized", "calibrated_twin", "oracle")
#: Reserved names and why they cannot run yet (none at present; :func:`register_strategy` clears an entry).
PLANNED: dict[str, str] = {}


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
