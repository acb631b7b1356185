"""Shared fixtures: the study scripts of bench/, loaded as modules."""

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _bench_script(name):
    """Import ``bench/<name>.py`` (a script, not a package module) as module ``name``."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "bench" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod            # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="session")
def vp():
    """bench/validate_paper.py"""
    return _bench_script("validate_paper")


@pytest.fixture(scope="session")
def cv():
    """bench/crossval_liggghts.py"""
    return _bench_script("crossval_liggghts")
