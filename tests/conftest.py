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


@pytest.fixture(scope="session")
def small():
    """--set overrides of a small nightly that still runs every stage (seconds)."""
    return ["tune.loads_kg=[10.0, 50.0]", "tune.aco_ants=6", "tune.aco_iterations=2",
            "tune.excitation_s=2.0", "tune.objective_seeds=1", "tune.screen_keep=2",
            "tune.grid_kp_v_per_nm=[3.5, 5.0]", "tune.grid_ki_v_per_nm_s=[300.0, 2700.0]",
            "tune.grid_kd_v_s_per_nm=[0.0]", "tune.grid_eta_p=[0.0, 30.0]",
            "tune.grid_eta_i=[0.0]", "tune.grid_eta_d=[0.0]", "tune.grid_dead_zone_n=[0.3]"]
