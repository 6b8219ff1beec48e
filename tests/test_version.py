"""The package version comes from the installed distribution's metadata (set once, in pyproject.toml)."""

from __future__ import annotations

from importlib import metadata
from pathlib import Path

import pytest

import amb_env


def test_version_is_the_distribution_metadata():
    try:
        expected = metadata.version(amb_env.DISTRIBUTION)
    except metadata.PackageNotFoundError:
        pytest.skip("amb-fault-gym is not installed (bare checkout)")
    assert amb_env.__version__ == expected


def test_version_falls_back_when_not_installed():
    assert amb_env._package_version("amb-fault-gym-not-a-distribution") == "0+unknown"


def test_no_version_literal_beside_pyproject():
    """``__version__`` must not be a string literal that can drift from pyproject.toml."""
    assert '__version__ = "' not in Path(amb_env.__file__).read_text(encoding="utf-8")
