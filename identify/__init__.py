"""Identification: friction, torque ripple and buffer damping from the rig's recordings."""

from .buffer import BufferSettings, fit_buffer
from .friction import FrictionData, FrictionSettings, fit_friction, torque_balance
from .result import FORMAT, Estimate, IdentifiedRig
from .ripple import RippleSettings, fit_ripple
from .run import IdentifyError, IdentifySettings, identify, write_outputs

__all__ = [
    "FORMAT",
    "BufferSettings",
    "Estimate",
    "FrictionData",
    "FrictionSettings",
    "IdentifiedRig",
    "IdentifyError",
    "IdentifySettings",
    "RippleSettings",
    "fit_buffer",
    "fit_friction",
    "fit_ripple",
    "identify",
    "torque_balance",
    "write_outputs",
]
