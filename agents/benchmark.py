"""The detector benchmark: every baseline and saved agent on one held-out episode set.

Baselines are fitted on ``train_episodes`` training episodes (training seeds, see
:mod:`agents.episodes`), then every detector is scored on the ``episodes`` evaluation
episodes of ``seed``. Roll-outs go through :func:`agents.sweep.run_episodes` (parallel,
resumable); fitting and scoring run in this process, so results do not depend on the
executor. Every fitted baseline with features also gets its unknown and severity heads
(:func:`agents.open_set.fit_heads`, on the same training blocks), and the scores add
``severity_mae`` / ``severity_interval_coverage`` where a detector has a severity head.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from agents import BASELINES, Agent, fit_baselines, load_agent
from agents.episodes import DEFAULT_ENV_KWARGS, FAULT_STATES, episode_specs, flat_blocks, get_env, stack_records
from agents.evaluation import accuracy_at_severity, evaluate_agent
from agents.open_set import episode_details, fit_heads, severity_metrics
from agents.sweep import run_episodes

AGENT_SUFFIX = ".agent"
#: Evaluation kwargs of ``world="fleet"``: ``AMBPump-v1``'s world (as ``amb_env.FLEET_KWARGS``).
FLEET_WORLD: dict[str, Any] = {"unit": "random", "flow_range_rel": (0.5, 1.3), "temperature_range_c": (10.0, 60.0)}
WORLDS = ("ideal", "fleet")


def env_kwargs_for(rig: str, episode_blocks: int | None = None,
                   overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Benchmark environment kwargs: :data:`~agents.episodes.DEFAULT_ENV_KWARGS`, the rig,
    the episode length and any ``overrides`` (lists become tuples)."""
    kw = dict(DEFAULT_ENV_KWARGS, rig=rig)
    if episode_blocks is not None:
        kw["episode_blocks"] = int(episode_blocks)
    for k, v in (overrides or {}).items():
        kw[k] = tuple(v) if isinstance(v, list) else v
    return kw


def agent_paths(paths: list[str]) -> list[Path]:
    """Saved agents among ``paths`` (files, or directories searched for ``*.agent``)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out += sorted(p.rglob(f"*{AGENT_SUFFIX}"))
        elif p.exists():
            out.append(p)
        else:
            raise FileNotFoundError(f"--agents {p}: no such file or directory")
    return out


def records(env_kw: dict, n: int, seed: int, train: bool, sweep: dict[str, Any]):
    """Stacked records of an episode set (rolled out or resumed through ``sweep`` options)."""
    specs = episode_specs(n, seed, env_kw, train=train)
    return stack_records(run_episodes(specs, desc="train episodes" if train else "eval episodes", **sweep))


#: Default training episodes of the supervised classifier, per training episode of the others.
SUPERVISED_TRAIN_FACTOR = 3
SUPERVISED = ("supervised", "supervised_mlp")


def supervised_episodes(train_episodes: int, supervised_train_episodes: int | None = None) -> int:
    """Training episodes of the supervised classifiers (default ``SUPERVISED_TRAIN_FACTOR`` x)."""
    return (SUPERVISED_TRAIN_FACTOR * int(train_episodes) if supervised_train_episodes is None
            else int(supervised_train_episodes))


def fitted_baselines(env_kw: dict, train_episodes: int, seed: int, sweep: dict[str, Any],
                     names: tuple[str, ...] = BASELINES,
                     supervised_train_episodes: int | None = None) -> dict[str, Agent]:
    """Baselines fitted on the training episodes of ``seed``.

    The supervised classifiers get the first ``supervised_train_episodes`` training
    episodes (default ``SUPERVISED_TRAIN_FACTOR * train_episodes``; they keep improving
    with data where the fitted paper classifiers saturate), the others the first
    ``train_episodes``; both are prefixes of one training set (training seeds).
    """
    n_sup = supervised_episodes(train_episodes, supervised_train_episodes)
    sup = tuple(n for n in names if n in SUPERVISED)
    rest = tuple(n for n in names if n not in SUPERVISED)
    train = records(env_kw, max(int(train_episodes), n_sup) if sup else int(train_episodes), seed, True, sweep)
    space = get_env(env_kw).observation_space
    out: dict[str, Agent] = {}
    for group, n in ((rest, int(train_episodes)), (sup, n_sup)):
        if group:
            obs, truth = flat_blocks({k: v[:n] for k, v in train.items()})
            out.update(fit_heads(fit_baselines(space, obs, truth, seed=seed, names=group), obs, truth, seed=seed))
    return {n: out[n] for n in names}


def score(agents: dict[str, Agent], batch, space) -> dict[str, dict[str, Any]]:
    """Metrics of every agent on the stacked evaluation records (space-checked first)."""
    out = {}
    for name, agent in agents.items():
        agent.check_space(space)
        m = evaluate_agent(agent, batch)
        pred, info = episode_details(agent, batch)
        m.update(severity_metrics(pred, info, batch, FAULT_STATES[1:]))
        m["accuracy_severity_ge_0.5"] = accuracy_at_severity(pred, batch, 0.5)
        m["accuracy_severity_ge_0.5_stationary"] = accuracy_at_severity(pred, batch, 0.5, stationary_only=True)
        out[name] = m
    return out


def run_benchmark(rig: str = "A", episodes: int = 40, seed: int = 0, train_episodes: int = 60,
                  agents: list[str] | None = None, out_dir: str | Path | None = None,
                  executor: str = "local", workers: int = 2, address: str | None = None,
                  episode_blocks: int | None = None, progress: bool = True,
                  env_overrides: dict[str, Any] | None = None,
                  supervised_train_episodes: int | None = None, trust_pickle: bool = False,
                  world: str = "ideal") -> dict[str, Any]:
    """Run the benchmark; returns ``{"detectors": {name: metrics}, ...}`` (see the script).

    ``world``: where the evaluation episodes run. ``"ideal"``: the plant is the nominal
    model the detectors are built and trained on (``AMBPump-v0``'s world); ``"fleet"``:
    ``AMBPump-v1``'s world (:data:`FLEET_WORLD`: a random unit of the training split, flow
    and temperature per episode), while the detectors stay built and trained on the
    nominal model, so the result is what a nominal-model diagnosis does on real units.

    ``supervised_train_episodes``: see :func:`fitted_baselines`. The saved ``agents`` are
    loaded (and space-checked) first, so a refused file stops the run before any roll-out;
    ``trust_pickle``: see :func:`agents.load_agent` (runs arbitrary code from the files).
    """
    t0 = time.perf_counter()
    env_kw = env_kwargs_for(rig, episode_blocks, env_overrides)
    sweep = {"out_dir": out_dir, "executor": executor, "workers": workers, "address": address,
             "progress": progress}
    loaded = [load_agent(p, trust_pickle=trust_pickle) for p in agent_paths(agents or [])]
    space = get_env(env_kw).observation_space
    for a in loaded:
        a.check_space(space)
    n_sup = supervised_episodes(train_episodes, supervised_train_episodes)
    dets: dict[str, Agent] = fitted_baselines(env_kw, train_episodes, seed, sweep,
                                              supervised_train_episodes=n_sup)
    for a in loaded:
        if a.name not in dets:  # e.g. the fitted baselines saved in an earlier out dir
            dets[a.name] = a
    eval_kw = {**env_kw, **(FLEET_WORLD if world == "fleet" else {})}
    batch = records(eval_kw, episodes, seed, False, sweep)
    results = score(dets, batch, space)
    if out_dir is not None:
        for name in BASELINES:
            dets[name].save(Path(out_dir) / "agents" / f"{name}{AGENT_SUFFIX}")
    return {
        "rig": rig, "episodes": int(episodes), "seed": int(seed), "train_episodes": int(train_episodes),
        "supervised_train_episodes": n_sup, "episode_blocks": int(env_kw["episode_blocks"]),
        "env_kwargs": {k: v for k, v in env_kw.items()}, "world": world,
        "eval_env_kwargs": {k: v for k, v in eval_kw.items()},
        "executor": executor, "workers": int(workers), "wall_time_s": time.perf_counter() - t0,
        "detectors": results,
    }
