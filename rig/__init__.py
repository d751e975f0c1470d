"""The rig: parameters, linear model, controllers, scenarios and the compiled simulator."""

from .controllers import (
    Controller,
    ControllerConfig,
    FeedForward,
    LearningSettings,
    PIDGains,
    RBFNet,
)
from .errors import ConfigError, LowgError, SimulationError
from .kernel import rbf_step
from .linear import (
    TransferFunction,
    discretise,
    drum_state_space,
    one_sample_slope_nm_per_v,
    tf_buffer,
    tf_torque_over_voltage,
    tf_torque_over_voltage_minimal,
)
from .loop import LoopParams
from .params import (
    BufferGeometry,
    BufferOverride,
    FrictionParams,
    Harmonic,
    LoadCurve,
    MotorParams,
    RigConfig,
    RigParams,
    RippleParams,
)
from .scenarios import Scenario, ScenarioConfig
from .sensors import SensorModel
from .simulator import SIGNALS, SimResult, SimSettings, simulate

__all__ = [
    "SIGNALS",
    "BufferGeometry",
    "BufferOverride",
    "ConfigError",
    "Controller",
    "ControllerConfig",
    "FeedForward",
    "FrictionParams",
    "Harmonic",
    "LearningSettings",
    "LoadCurve",
    "LoopParams",
    "LowgError",
    "MotorParams",
    "PIDGains",
    "RBFNet",
    "RigConfig",
    "RigParams",
    "RippleParams",
    "Scenario",
    "ScenarioConfig",
    "SensorModel",
    "SimResult",
    "SimSettings",
    "SimulationError",
    "TransferFunction",
    "discretise",
    "drum_state_space",
    "one_sample_slope_nm_per_v",
    "rbf_step",
    "simulate",
    "tf_buffer",
    "tf_torque_over_voltage",
    "tf_torque_over_voltage_minimal",
]
