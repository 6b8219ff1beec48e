"""Parallel, resumable roll-out of episode sets: inline, local process pool or Dask.

Every episode is rolled out from its own seed by a worker that builds its environment once
(:func:`agents.episodes.get_env`) and runs BLAS single-threaded, so a record does not
depend on the executor, the worker count or the order of completion; records are
returned sorted by episode index. With ``out_dir`` each finished record is written
atomically to ``out_dir/episodes/<set tag>/NNNNN.npz`` as it arrives, and a later call
with the same set loads those instead of rolling them out again (resume after a kill).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from collections.abc import Iterable
from functools import lru_cache
from pathlib import Path

from agents.episodes import EpisodeSpec, load_record, rollout, save_record
from amb_env._io import atomic_write_text, cache_key


def _single_thread_env() -> None:
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ[var] = "1"


def rollout_1t(spec: EpisodeSpec):
    """:func:`~agents.episodes.rollout` with BLAS limited to one thread (same bits everywhere)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return rollout(spec)


@lru_cache(maxsize=1)
def env_code_fingerprint() -> str:
    """Hash of the environment's source (``amb_env`` and ``detectors`` packages).

    Part of :func:`set_tag`, so records cached by another version of the environment are
    never mixed into a resumed sweep.
    """
    import amb_env
    import detectors

    h = hashlib.sha1()
    for pkg in (amb_env, detectors):
        if pkg.__file__ is None:  # a namespace package: no installed source to hash
            raise RuntimeError(f"{pkg.__name__}.__file__ is None; install the package from its source tree")
        root = Path(pkg.__file__).parent
        for f in sorted(root.rglob("*.py")):
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _description(specs: list[EpisodeSpec]) -> str:
    """Every input of an episode set's records (env code, seeds, options, env kwargs), as JSON."""
    return json.dumps([env_code_fingerprint()] + [[s.index, s.seed, s.options, sorted(s.env_kwargs.items())]
                                                  for s in specs], sort_keys=True, default=str)


def set_tag(specs: list[EpisodeSpec]) -> str:
    """Short hash identifying an episode set (seeds, options, env kwargs, env code)."""
    return cache_key("episodes", _description(specs), length=12)


MANIFEST = "manifest.json"


def _warn(msg: str) -> None:
    print(f"warning: {msg}", file=sys.stderr)


def _open_cache(folder: Path, specs: list[EpisodeSpec]) -> bool:
    """Check (or write) the folder's manifest; ``False`` when its records must not be reused.

    The manifest holds :func:`_description` of the set, so a cache folder is reused only
    for exactly the inputs it was made from (a tag collision or a hand-copied folder
    is recomputed, never mixed in).
    """
    desc = _description(specs)
    path = folder / MANIFEST
    if path.exists():
        try:
            same = json.loads(path.read_text())["description"] == desc
        except (OSError, ValueError, KeyError, TypeError):
            same = False
        if same:
            return True
        _warn(f"{path} does not describe this episode set (other options or code, or damaged); "
              "its records are recomputed")
    elif any(folder.glob("*.npz")):
        _warn(f"{folder} holds records without a manifest (an older version); they are recomputed")
    for stale in folder.glob("*.npz"):  # removed first, so an interrupted rerun cannot reuse them
        stale.unlink()
    atomic_write_text(path, json.dumps({"description": desc}) + "\n")
    return False


def _load_cached(path: Path, spec: EpisodeSpec) -> dict | None:
    """The cached record of ``spec`` at ``path``, or ``None`` (with a warning) if unusable."""
    try:
        rec = load_record(path)
        ok = int(rec["index"]) == spec.index and int(rec["seed"]) == spec.seed
    except Exception as exc:  # noqa: BLE001 (any damage: truncated zip, bad pickle, missing key)
        _warn(f"cached episode {path} cannot be read ({type(exc).__name__}: {exc}); recomputing it")
        return None
    if not ok:
        _warn(f"cached episode {path} is not episode {spec.index} (seed {spec.seed}); recomputing it")
        return None
    return rec


def _progress(total: int, desc: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, file=sys.stderr, disable=not enabled, leave=False)


def _iter_local(pending: list[EpisodeSpec], workers: int) -> Iterable:
    if workers <= 0:
        for s in pending:
            yield s.index, rollout_1t(s)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    _single_thread_env()
    from amb_env.envs.process import exit_with_parent

    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=exit_with_parent) as pool:
        futs = {pool.submit(rollout_1t, s): s.index for s in pending}
        for f in as_completed(futs):
            yield futs[f], f.result()


def _iter_dask(pending: list[EpisodeSpec], workers: int, address: str | None) -> Iterable:
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if address is None:
        _single_thread_env()
        cluster = LocalCluster(n_workers=max(workers, 1), threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None)
    client = Client(address or cluster)
    try:
        futs = client.map(rollout_1t, pending, pure=False)
        index = {f.key: s.index for f, s in zip(futs, pending, strict=True)}
        for f in as_completed(futs):
            yield index[f.key], f.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run_episodes(specs: list[EpisodeSpec], out_dir: str | Path | None = None, executor: str = "local",
                 workers: int = 2, address: str | None = None, progress: bool = True,
                 desc: str = "episodes") -> list[dict]:
    """Roll out (or resume) an episode set.

    Parameters
    ----------
    specs : list of EpisodeSpec
    out_dir : path, optional
        Persist / resume per-episode records here.
    executor : {"local", "dask"}
        ``local``: a spawn process pool of ``workers`` (0 = in this process); ``dask``: a
        ``distributed.Client`` on ``address``, or a loopback ``LocalCluster`` of
        ``workers`` single-threaded processes when ``address`` is None.
    workers : int
    address : str, optional
        Scheduler address, e.g. ``tcp://10.0.0.5:8786``.
    progress : bool
        tqdm bar on stderr.

    Returns
    -------
    list of dict
        Records sorted by episode index.
    """
    if executor not in ("local", "dask"):
        raise ValueError(f"executor = {executor!r}: allowed values are ('local', 'dask')")
    folder = Path(out_dir) / "episodes" / set_tag(specs) if out_dir is not None else None
    done: dict[int, dict] = {}
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
        if _open_cache(folder, specs):
            for s in specs:
                p = folder / f"{s.index:05d}.npz"
                if p.exists() and (rec := _load_cached(p, s)) is not None:
                    done[s.index] = rec
    pending = [s for s in specs if s.index not in done]
    bar = _progress(len(specs), desc, progress)
    bar.update(len(done))
    if pending:
        it = (_iter_dask(pending, workers, address) if executor == "dask"
              else _iter_local(pending, workers if len(pending) > 1 else 0))
        for idx, rec in it:
            if folder is not None:
                save_record(folder / f"{idx:05d}.npz", rec)
            done[idx] = rec
            bar.update(1)
    bar.close()
    return [done[s.index] for s in sorted(specs, key=lambda s: s.index)]
