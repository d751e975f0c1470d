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


@pytest.fixture(scope="session")
def dask_cluster():
    """A Dask LocalCluster of two one-thread worker processes on 127.0.0.1."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        yield cluster
