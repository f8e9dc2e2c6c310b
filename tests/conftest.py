"""Fixtures shared by the test modules: the default config (config/odin.yaml) and its model."""

import pytest

from uvmsd.cli import DEFAULT_CONFIG
from uvmsd.config import load_config
from uvmsd.model import build_model


@pytest.fixture(scope="module")
def cfg():
    return load_config(DEFAULT_CONFIG)


@pytest.fixture(scope="module")
def model(cfg):
    return build_model(cfg.plant)
