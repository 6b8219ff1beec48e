"""Shared command-line checks of the scripts: refuse a bad argument before any work starts.

Every script builds its parser with :func:`parser` (which adds ``--debug``), uses the
``type=`` functions below and wraps its entry point in :func:`main_guard`. A bad argument
then ends the script with exit status 2 and one line on stderr::

    error: --NAME: VALUE: <what is wrong>; <fix>

without a traceback (unless ``--debug`` is given), before any model is built, record
simulated or agent trained. Only the standard library is imported here, so the checks
take milliseconds; checks that need the package (fault and effect specs) import only its
light modules.
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import re
import sys
import tempfile
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, Protocol

EXIT_USAGE = 2
EXIT_FAILURE = 1


class CliError(Exception):
    """A bad argument: ``CliError("--out", value, "is a directory", "give a file name")``."""

    def __init__(self, option: str, value: object, problem: str, fix: str = "") -> None:
        self.option, self.value, self.problem, self.fix = option, value, problem, fix
        text = ": ".join(str(part) for part in (option, value, problem) if str(part))
        super().__init__(f"{text}; {fix}" if fix else text)


class _Parser(argparse.ArgumentParser):
    """``ArgumentParser`` whose errors are one :class:`CliError` line (no usage dump)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        m = re.match(r"argument ([^:]+): (.*)", message, re.S)
        if m:
            opt = m.group(1).split("/")[-1]
            rest = m.group(2)
            c = re.match(r"invalid choice: (.*) \(choose from (.*)\)", rest)
            if c:
                raise CliError(opt, c.group(1), "invalid choice", f"choose one of {c.group(2)}")
            v = re.match(r"invalid \S+ value: (.*)", rest)
            if v:
                raise CliError(opt, v.group(1), "not a valid value", "see --help")
            if rest.startswith("expected"):
                raise CliError(opt, "(no value)", rest, f"give {opt} VALUE (see --help)")
            raise CliError(opt, "", rest)  # a type= check: "VALUE: problem; fix"
        m = re.match(r"the following arguments are required: (.*)", message)
        if m:
            first = m.group(1).split(", ")[0]
            raise CliError(first, "(missing)", "required", f"give {first} VALUE (see --help)")
        m = re.match(r"unrecognized arguments: (.*)", message)
        if m:
            raise CliError("", m.group(1), "unrecognized argument(s)", "see --help")
        raise CliError("", "", message, "see --help")


def parser(description: str | None, **kwargs: object) -> argparse.ArgumentParser:
    """An argument parser with one-line errors and a ``--debug`` flag."""
    p = _Parser(description=description, **kwargs)  # type: ignore[arg-type]
    p.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    return p


class ScriptMain(Protocol):
    """A script's ``main``: ``main()`` reads ``sys.argv``, ``main(argv)`` a given list."""

    def __call__(self, argv: list[str] | None = None) -> int: ...


def main_guard(main: Callable[[list[str]], int | None]) -> ScriptMain:
    """Wrap ``main(argv)``: :class:`CliError` -> exit 2, other errors -> exit 1, one line each.

    With ``--debug`` in ``argv`` every error propagates with its traceback.
    """

    @functools.wraps(main)
    def wrapped(argv: list[str] | None = None) -> int:
        argv = list(sys.argv[1:] if argv is None else argv)
        debug = "--debug" in argv
        try:
            status = main(argv)
        except CliError as exc:
            if debug:
                raise
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        except KeyboardInterrupt:
            print("error: interrupted", file=sys.stderr)
            return 130
        except Exception as exc:  # noqa: BLE001 (one line instead of a traceback)
            if debug:
                raise
            print(f"error: {type(exc).__name__}: {exc} (run again with --debug for the traceback)",
                  file=sys.stderr)
            return EXIT_FAILURE
        return 0 if status is None else int(status)

    return wrapped


# ---------------------------------------------------------------- numbers
def _number(text: str, kind: type) -> float | int:
    try:
        value = kind(text)
    except (TypeError, ValueError):
        what = "an integer; give a whole number" if kind is int else "a number; give a decimal number"
        raise argparse.ArgumentTypeError(f"{text}: not {what}") from None
    if kind is float and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text}: not finite; give a finite number")
    return value


def _ranged(kind: type, lo: float | None, hi: float | None, lo_open: bool, unit: str) -> Callable[[str], float]:
    left, u = ("(" if lo_open else "["), (f" {unit}" if unit else "")
    span = f"{left}{'-inf' if lo is None else f'{lo:g}'}, {'inf' if hi is None else f'{hi:g}'}]{u}"

    def check(text: str) -> float:
        v = _number(text, kind)
        if (lo is not None and (v < lo or (lo_open and v == lo))) or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"{text}: out of range; give a value in {span}")
        return v

    check.__name__ = kind.__name__  # argparse names the type in its messages
    return check


def int_range(lo: int | None = None, hi: int | None = None) -> Callable[[str], int]:
    """``type=`` for an integer in ``[lo, hi]``."""
    return _ranged(int, lo, hi, False, "")  # type: ignore[return-value]


def finite_float(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
                 unit: str = "") -> Callable[[str], float]:
    """``type=`` for a finite float in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``) [``unit``]."""
    return _ranged(float, lo, hi, lo_open, unit)


positive_int = int_range(1)
nonneg_int = int_range(0)
seed_int = int_range(0, 2**32 - 1)


# ---------------------------------------------------------------- paths
def _probe_dir(d: Path) -> str | None:
    """Why files cannot be created in the existing directory ``d`` (``None``: they can)."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=".write-probe.", dir=d)
    except OSError as exc:
        return f"cannot create files in {d} ({exc.strerror or exc})"
    os.close(fd)
    os.unlink(tmp)
    return None


def _creatable_dir(d: Path) -> str | None:
    """Why ``d`` cannot be used or created as a directory (``None``: it can)."""
    probe = d
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        return f"{probe} is not a directory"
    return _probe_dir(probe)


def writable_file(text: str, suffixes: Sequence[str] | None = None) -> Path:
    """``type=`` for an output file: not a directory, in a (creatable) writable directory.

    ``suffixes`` (lower case, e.g. ``(".npz", ".mat", ".csv")``) restricts the extension,
    compared case-insensitively.
    """
    path = Path(text)
    if not text or text.endswith(("/", os.sep)) or path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: is a directory; give a file name")
    if suffixes is not None and path.suffix.lower() not in suffixes:
        raise argparse.ArgumentTypeError(f"{text}: extension {path.suffix or '(none)'!r} is not "
                                         f"supported; end the name in one of {', '.join(suffixes)}")
    if path.exists() and not path.is_file():
        raise argparse.ArgumentTypeError(f"{text}: exists and is not a regular file; give a file name")
    why = _creatable_dir(path.parent if str(path.parent) else Path("."))
    if why:
        raise argparse.ArgumentTypeError(f"{text}: {why}; choose a writable location")
    return path


def file_with(suffixes: Sequence[str]) -> Callable[[str], Path]:
    """``type=`` for :func:`writable_file` with the allowed ``suffixes``."""
    check = functools.partial(writable_file, suffixes=tuple(suffixes))
    check.__name__ = "file"  # type: ignore[attr-defined]  # argparse names the type in errors
    return check


def writable_dir(text: str) -> Path:
    """``type=`` for an output directory: an existing writable one, or one that can be created."""
    path = Path(text)
    if not text:
        raise argparse.ArgumentTypeError("'': empty; give a directory name")
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: exists and is not a directory; give a directory name")
    why = _creatable_dir(path)
    if why:
        raise argparse.ArgumentTypeError(f"{text}: {why}; choose a writable location")
    return path


def readable_file(text: str) -> Path:
    """``type=`` for an input file that exists and can be read."""
    path = Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"{text}: no such file; check the path")
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{text}: not a regular file; give a file")
    try:
        with path.open("rb") as fh:
            fh.read(1)
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"{text}: cannot be read ({exc.strerror or exc}); "
                                         "check its permissions") from None
    return path


def json_object(text: str) -> dict:
    """``type=`` for a JSON object (``--env-kwargs``)."""
    import json

    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"{text}: not valid JSON ({exc.msg}); "
                                         "give an object like '{\"key\": 1}'") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"{text}: a JSON {type(value).__name__}, not an object; "
                                         "give an object like '{\"key\": 1}'")
    return value


def check(ok: bool, option: str, value: object, problem: str, fix: str = "") -> None:
    """Raise :class:`CliError` unless ``ok`` (for checks across several options)."""
    if not ok:
        raise CliError(option, value, problem, fix)


def spec_error(option: str, value: object, exc: Exception) -> CliError:
    """A :class:`CliError` from a parser's ``ValueError`` (``--fault``, ``--effect`` specs)."""
    text = str(exc)
    for prefix in (f"{option} {value!r}: ", f"{option} {value}: "):
        text = text.removeprefix(prefix)
    return CliError(option, value, text)


def check_effects(specs: Iterable[str], option: str = "--effect") -> None:
    """Parse ``NAME[:k=v,...]`` effect specs and check their values against the catalog bounds."""
    from amb_env.model.effects import check_effect_values, parse_effect_spec

    for spec in specs:
        try:
            check_effect_values(*parse_effect_spec(spec))
        except (ValueError, KeyError) as exc:
            raise spec_error(option, spec, exc) from None


def check_executor(executor: str, address: str | None) -> None:
    """``--address`` only with ``--executor dask``."""
    check(address is None or executor == "dask", "--address", address, "needs --executor dask",
          "add --executor dask or drop --address")


def sweep_options(a: argparse.Namespace, out: Path, progress: bool) -> dict[str, Any]:
    """:func:`agents.sweep.run_episodes` options of a script's ``--executor``, ``--workers``, ``--address``."""
    return {"out_dir": out, "executor": a.executor, "workers": a.workers, "address": a.address, "progress": progress}


def precheck(parse: Callable[[list[str]], object]) -> None:
    """Check ``sys.argv`` with ``parse`` before a script's heavy module imports.

    Called at module level under ``if __name__ == "__main__":``, above the heavy imports,
    so a bad argument exits with status 2 in milliseconds; ``--help`` exits 0 there too.
    """
    status = main_guard(lambda argv: (parse(argv), 0)[1])(sys.argv[1:])
    if status:
        sys.exit(status)


def as_option(option: str, type_fn: Callable[[str], object], value: str) -> object:
    """Apply a ``type=`` check to ``value`` outside argparse; :class:`CliError` naming ``option``."""
    try:
        return type_fn(value)
    except argparse.ArgumentTypeError as exc:
        raise CliError(option, "", str(exc)) from None


def check_env_overrides(rig: str, episode_blocks: int | None, overrides: dict | None,
                        option: str = "--env-kwargs") -> None:
    """The ``--env-kwargs`` of a benchmark script with its ``--rig`` and ``--episode-blocks``,
    checked in the precheck (before the agents and detectors are imported): ``EnvConfig``
    only, no environment is built."""
    if overrides:
        kw = {"rig": rig, **({"episode_blocks": episode_blocks} if episode_blocks is not None else {}), **overrides}
        check_env_kwargs(kw, option)


def check_env_kwargs(env_kw: dict, option: str = "--env-kwargs") -> None:
    """Check environment kwargs with :class:`amb_env.envs.config.EnvConfig` (no env is built)."""
    from amb_env.envs.config import EnvConfig

    kw: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in env_kw.items() if k != "render_mode"}
    try:
        EnvConfig(**kw)
    except TypeError as exc:
        import dataclasses

        allowed = ", ".join(f.name for f in dataclasses.fields(EnvConfig))
        raise CliError(option, "", f"{exc}", f"allowed keys: {allowed}") from None
    except ValueError as exc:
        raise CliError(option, "", str(exc)) from None


def add_sweep_options(ap: argparse.ArgumentParser) -> None:
    """``--executor``, ``--address`` and ``--workers`` of the episode-sweep scripts (check with
    :func:`check_sweep_options` after parsing)."""
    ap.add_argument("--executor", default="local", choices=("local", "dask"))
    ap.add_argument("--address", default=None, help="Dask scheduler, e.g. tcp://127.0.0.1:8786")
    ap.add_argument("--workers", type=nonneg_int, default=2, help="worker processes (local pool or LocalCluster)")


def check_sweep_options(a: argparse.Namespace) -> None:
    """``--address`` only with ``--executor dask``."""
    check(a.address is None or a.executor == "dask", "--address", a.address, "needs --executor dask",
          "add --executor dask or drop --address")
