import pytest

from pipeline.config import load_config
from rig.paper import PaperSetup


@pytest.fixture(scope="session")
def cfg():
    """The default rig config, data/rig.toml (the paper's rig)."""
    return load_config()


@pytest.fixture(scope="session")
def setup(cfg):
    """The paper's figures computed from the default config."""
    return PaperSetup(cfg.rig, cfg.controller, cfg.scenarios, cfg.simulator)
