"""The identifiers lowg writes into folder names, C sources, HTML and terminals: a rig id
and a run id. Each is checked against its pattern where it is read (a config, a gain
table, a runs folder), so no other text than these characters ever reaches them."""

import re

__all__ = ["RIG_ID", "RIG_ID_RULE", "RUN_ID", "is_rig_id", "is_run_id"]

RIG_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")  # a rig id names a folder
RIG_ID_RULE = "letters, digits and . _ -, starting with a letter or digit, at most 100"
# A run folder's name: the UTC time, a hash of the inputs, a counter on a collision.
RUN_ID = re.compile(r"\d{8}T\d{6}Z-[0-9a-f]{8}(-\d+)?")


def is_rig_id(value: object) -> bool:
    """Whether ``value`` is a string that may name a rig (:data:`RIG_ID`)."""
    return isinstance(value, str) and RIG_ID.fullmatch(value) is not None


def is_run_id(value: object) -> bool:
    """Whether ``value`` is a string that may name a run folder (:data:`RUN_ID`)."""
    return isinstance(value, str) and RUN_ID.fullmatch(value) is not None
