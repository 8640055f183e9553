"""Who is who on the bus: module ids, swarm names, and the ids reserved for the processes."""

from __future__ import annotations

import re

PREFIX = "artpark"
"""Every key of every swarm is under ``artpark/``."""

COORDINATOR = "coordinator"
RECORDER = "recorder"
LAUNCHER = "launcher"
RESERVED = (COORDINATOR, RECORDER, LAUNCHER)
"""Ids of the processes that are not modules; no module may take one."""

MAX_MODULES = 64
"""Modules in one swarm: each is an OS process of ~60 MB (a Tick carries one state of each)."""

ID_PATTERN = r"^[A-Za-z0-9_-]{1,64}$"
"""Swarm names and module ids: one plain key chunk (no '/', '*', '$', '?', '#')."""

_ID_RE = re.compile(ID_PATTERN)


def is_id(name: str) -> bool:
    """True for a plain key chunk (:data:`ID_PATTERN`)."""
    return bool(_ID_RE.match(name))


def check_id(name: str, what: str) -> str:
    """``name`` if it is a plain key chunk; ValueError naming ``what`` otherwise."""
    if not is_id(name):
        raise ValueError(f"{what} {name!r} is not a plain key chunk (letters, digits, _ and -)")
    return name
