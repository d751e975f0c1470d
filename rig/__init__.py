"""The rig: parameters, linear model, controllers, scenarios and the compiled simulator.

Its names are imported when first asked for (``from lowg.rig import Controller``), so that
importing one small module of the room (``lowg.rig.params``) does not compile or load the
kernel, scipy and pandas: a command line that needs none of them starts in a fraction of
the time."""

import importlib

_WHERE = {
    "Controller": "controllers",
    "ControllerConfig": "controllers",
    "FeedForward": "controllers",
    "LearningSettings": "controllers",
    "PIDGains": "controllers",
    "RBFNet": "controllers",
    "ConfigError": "lowg.core.errors",
    "LowgError": "lowg.core.errors",
    "SimulationError": "lowg.core.errors",
    "rbf_step": "kernel",
    "TransferFunction": "linear",
    "discretise": "linear",
    "drum_state_space": "linear",
    "one_sample_slope_nm_per_v": "linear",
    "tf_buffer": "linear",
    "tf_torque_over_voltage": "linear",
    "tf_torque_over_voltage_minimal": "linear",
    "LoopParams": "loop",
    "BufferGeometry": "params",
    "BufferOverride": "params",
    "FrictionParams": "params",
    "Harmonic": "params",
    "LoadCurve": "params",
    "MotorParams": "params",
    "RigConfig": "params",
    "RigParams": "params",
    "RippleParams": "params",
    "Scenario": "scenarios",
    "ScenarioConfig": "scenarios",
    "SensorModel": "sensors",
    "SIGNALS": "simulator",
    "SimResult": "simulator",
    "SimSettings": "simulator",
    "simulate": "simulator",
}  # each name: the module that defines it (of this room, or the infrastructure's)


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    where = _WHERE[name]
    module = importlib.import_module(where if "." in where else f"{__name__}.{where}")
    value = getattr(module, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_WHERE})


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
