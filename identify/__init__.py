"""Identification: friction, torque ripple and buffer from the rig's recordings, over loads."""

from .buffer import BufferFit, BufferSettings, fit_buffer
from .friction import FrictionData, FrictionFit, FrictionSettings, fit_friction, torque_balance
from .loads import LoadModel, choose_kind, load_basis
from .result import (
    FORMAT,
    Estimate,
    IdentifiedRig,
    describe_plant,
    read_identified,
    rig_with,
)
from .ripple import RippleFit, RippleSettings, fit_ripple
from .run import IdentifyError, IdentifySettings, identify, unique_recordings, write_outputs

__all__ = [
    "FORMAT",
    "BufferFit",
    "BufferSettings",
    "Estimate",
    "FrictionData",
    "FrictionFit",
    "FrictionSettings",
    "IdentifiedRig",
    "IdentifyError",
    "IdentifySettings",
    "LoadModel",
    "RippleFit",
    "RippleSettings",
    "choose_kind",
    "describe_plant",
    "fit_buffer",
    "fit_friction",
    "fit_ripple",
    "identify",
    "load_basis",
    "read_identified",
    "rig_with",
    "torque_balance",
    "unique_recordings",
    "write_outputs",
]
