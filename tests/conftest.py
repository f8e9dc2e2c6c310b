"""Fixtures shared by the test modules: the default config (config/odin.yaml) and its model."""

import glob
import importlib.util
import os
import sys
import sysconfig

import pytest


def _import_the_mutants() -> None:
    """Under ``make mutate``: the Python from ``mutants/``, the compiled core from the install.

    mutmut puts its mutated copy first on ``sys.path``, but the editable install's finder sits on
    ``sys.meta_path`` ahead of it and would hand the tests the unmutated tree; the copy has no
    ``_core`` extension, so that one module is still taken from the install.
    """
    sys.meta_path[:] = [f for f in sys.meta_path
                        if not type(f).__module__.startswith("_editable_skbc_")]
    core = glob.glob(f"{sysconfig.get_paths()['platlib']}/uvmsd/model/_core*")

    class CoreFinder:
        @staticmethod
        def find_spec(name: str, path: object = None, target: object = None):
            if name == "uvmsd.model._core" and core:
                return importlib.util.spec_from_file_location(name, core[0])
            return None

    sys.meta_path.insert(0, CoreFinder)


# mutmut's own run, or one mutant by hand: ``cd mutants; MUTANT_UNDER_TEST=<name> pytest ...``
if ("mutmut" in sys.modules or os.environ.get("MUTANT_UNDER_TEST")) and "uvmsd" not in sys.modules:
    _import_the_mutants()


@pytest.fixture(scope="module")
def cfg():
    from uvmsd.cli import DEFAULT_CONFIG  # imported here: after the redirect above
    from uvmsd.config import load_config

    return load_config(DEFAULT_CONFIG)


@pytest.fixture(scope="module")
def model(cfg):
    from uvmsd.model import build_model

    return build_model(cfg.plant)
