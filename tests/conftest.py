import signal

import pytest

from lowg.pipeline.config import load_config
from lowg.rig.paper import PaperSetup

# The tests send SIGINT to lowg as a terminal would. Started as a background job of a
# non-interactive shell, pytest inherits SIGINT ignored and would hand that on to every lowg
# it starts (an ignored signal stays ignored through exec, and lowg, as a Unix program does,
# keeps it so): take Python's own handler back first.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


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
    """A Dask LocalCluster of two one-thread worker processes on 127.0.0.1. Its scheduler's
    HTTP server on a free port: without an address it tries dask's 8787 first and warns
    (an error here) when another cluster or program holds it."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0") as cluster:
        yield cluster


@pytest.fixture(scope="session")
def hand_schedule(cfg):
    """A factory of small gain schedules built by hand (no tuning, seconds): per load a
    starting PID scaled with the load, the given learning rates, dead zone and derivative
    filter, the learned gains' box on the configured loop's margins (tune.grid.row_box),
    the model-based start net and the motor's feed-forward; the tuner's scores zero. With
    ``observer`` (rig.observer.ObserverSettings), each row has the observer designed on the
    rig's model at its load (an rbf_pid_observer table)."""
    import dataclasses

    from lowg.rig import FeedForward, PIDGains, RBFNet
    from lowg.rig.margins import LoopModel
    from lowg.rig.observer import COLUMNS as OBSERVER_COLUMNS
    from lowg.rig.observer import design, to_columns
    from lowg.tune.grid import row_box
    from lowg.tune.run import UNITS
    from lowg.tune.schedule import GainSchedule
    from lowg.tune.table import TUNER_COLUMNS

    def make(masses=(10.0, 50.0), *, eta=(30.0, 5.0, 100.0), dead_zone_n=0.5,
             filter_s=0.0, rig=None, controller=None, observer=None):
        rig, controller = rig or cfg.rig, controller or cfg.controller
        ts = controller.sample_time_s
        rows = []
        for m in masses:
            plant = rig.at_mass(m)
            gains = PIDGains(3.5 + 0.01 * m, 380.0 + m, 5e-4 + 2e-6 * m, filter_s)
            learning = dataclasses.replace(controller.rbf_pid, eta_p=eta[0], eta_i=eta[1],
                                           eta_d=eta[2], dead_zone_n=dead_zone_n)
            net = RBFNet.for_plant(plant, ts)
            ff = FeedForward.from_motor(plant.motor)
            row = {"mass_kg": m, "kp_v_per_nm": gains.kp_v_per_nm,
                   "ki_v_per_nm_s": gains.ki_v_per_nm_s, "kd_v_s_per_nm": gains.kd_v_s_per_nm,
                   "derivative_filter_s": filter_s, "eta_p": eta[0], "eta_i": eta[1],
                   "eta_d": eta[2], "dead_zone_n": dead_zone_n,
                   **dict.fromkeys(TUNER_COLUMNS, 0.0),
                   **row_box(LoopModel(plant, ts), gains, learning, cfg.margins),
                   "ff_accel_v_s2_per_m": ff.accel_gain_v_s2_per_m,
                   "ff_velocity_v_s_per_m": ff.velocity_gain_v_s_per_m}
            for j in range(6):
                row |= {f"rbf_centre_{j}_{i}": float(net.centres[j, i]) for i in range(3)}
                row |= {f"rbf_width_{j}": float(net.widths[j]),
                        f"rbf_weight_{j}": float(net.weights[j])}
            if observer is not None:
                row |= to_columns(design(plant, ts, observer, cfg.sensors))
            rows.append(row)
        units = {**UNITS, **(OBSERVER_COLUMNS if observer is not None else {})}
        return GainSchedule.from_rows(rows, units, {}, 0.0)

    return make


@pytest.fixture(scope="session")
def lab_criteria():
    """--set overrides of a lab whose requirement is looser than the paper's: the tests of
    the store, the command line and the report need a night that passes on a small tuning
    budget (the 95th percentile over realisations of the paper's 1 N sits at the limit
    there); what the paper's criteria reach is measured by bench/unseen_rigs.py and the
    figures of docs/."""
    return ["validate.fluctuation_n=3.0", "validate.fluctuation_fraction_at_max_load=0.01",
            "validate.decay_s=2.5", "validate.step_settle_s=3.0"]


@pytest.fixture(scope="session")
def small(lab_criteria):
    """--set overrides of a small nightly that still runs every stage (seconds); the paper's
    family alone (test_tune searches the observer's)."""
    return ["tune.loads_kg=[10.0, 50.0]", "tune.aco_ants=6", "tune.aco_iterations=2",
            "tune.excitation_s=2.0", "tune.objective_seeds=1", "tune.screen_keep=2",
            "tune.grid_kp_fraction=[0.75, 1.0]", "tune.grid_integral_corner_rad_s=[50.0, 100.0]",
            "tune.grid_derivative_time_s=[0.00015]", "tune.grid_eta_p=[0.0, 30.0]",
            "tune.grid_eta_i=[0.0]", "tune.grid_eta_d=[0.0]", "tune.grid_dead_zone_n=[0.3]",
            "tune.check_realisations=4", "tune.final_checks=2", "validate.realisations=8",
            'tune.families=["rbf_pid"]', *lab_criteria]


@pytest.fixture(scope="session")
def tiny(small):
    """The small nightly smaller still: one grid point, in this process (no workers)."""
    return [*small, "tune.n_jobs=1", "tune.aco_ants=2", "tune.aco_iterations=1",
            "tune.excitation_s=0.5", "tune.validation_s=3.5", "tune.screen_keep=1",
            "tune.grid_kp_fraction=[1.0]", "tune.grid_integral_corner_rad_s=[100.0]",
            "tune.grid_eta_p=[0.0]", "validate.paper_s=3.5"]
