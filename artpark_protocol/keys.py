"""The key space of one swarm: every key is built and parsed here, nowhere else.

All keys live under ``artpark/<swarm>/``:

======================================  ==========================  ==========================
key                                     topic                       sender
======================================  ==========================  ==========================
``clock``                               :data:`CLOCK`               coordinator
``module/<id>/state``                   :data:`STATE`               module <id>
``module/<id>/telemetry``               :data:`TELEMETRY`           module <id>
``module/<id>/motion``                  :data:`MOTION`              module <id> (driving as
                                                                    one chain: its follower
                                                                    follows it)
``module/<id>/event``                   :data:`MODULE_EVENT`        module <id>
``coordinator/event``                   :data:`COORDINATOR_EVENT`   coordinator
``coordinator/assign/<id>``             :data:`ASSIGN`              coordinator (to module <id>)
``coordinator/chain``                   :data:`CHAIN`               coordinator
``coordinator/resume/<id>``             :data:`RESUME`              coordinator (queryable:
                                                                    module <id>'s last state)
``module/<id>/status``                  :data:`STATUS`              module <id> (queryable:
                                                                    its state for a resuming
                                                                    coordinator)
``module/<id>/history``                 :data:`HISTORY`             module <id> (queryable:
                                                                    its last motions, for its
                                                                    restarted follower)
``recorder/progress``                   :data:`PROGRESS`            recorder (how far it has
                                                                    recorded: the coordinator
                                                                    holds the clock for it)
``alive/<member>``                      :data:`ALIVE`               the member (liveliness token)
======================================  ==========================  ==========================
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

from artpark_protocol.ids import COORDINATOR, PREFIX, RECORDER, RESERVED, check_id, is_id

CLOCK = "clock"
STATE = "state"
TELEMETRY = "telemetry"
MOTION = "motion"
MODULE_EVENT = "module_event"
COORDINATOR_EVENT = "coordinator_event"
ASSIGN = "assign"
CHAIN = "chain"
RESUME = "resume"
STATUS = "status"
HISTORY = "history"
PROGRESS = "progress"
ALIVE = "alive"

_MODULE_TOPICS = {"state": STATE, "telemetry": TELEMETRY, "event": MODULE_EVENT,
                  "status": STATUS, "motion": MOTION, "history": HISTORY}


def _is_module(chunk: str) -> bool:
    """A chunk that can name a module: a plain id that is not a process's (``coordinator``,
    ``recorder``, ``launcher``), so that ``module/coordinator/event`` can never pass for the
    coordinator's own key."""
    return is_id(chunk) and chunk not in RESERVED


def _module(name: str) -> str:
    check_id(name, "module")
    if name in RESERVED:
        raise ValueError(f"module {name!r} is a reserved id")
    return name


@dataclass(frozen=True)
class Key:
    """A parsed key: its swarm, its topic and the member it names (module id, an assignment's
    addressee, a liveliness token's owner; None for clock, chain and coordinator events)."""

    swarm: str
    topic: str
    member: str | None = None

    @property
    def sender(self) -> str:
        """Who may publish on this key: the named module for its own keys and its token, the
        recorder for its progress, the coordinator for everything else."""
        if self.topic == PROGRESS:
            return RECORDER
        if self.topic in (STATE, TELEMETRY, MOTION, MODULE_EVENT, STATUS, HISTORY, ALIVE):
            assert self.member is not None
            return self.member
        return COORDINATOR


def parse_key(key: str) -> Key:
    """The :class:`Key` of any swarm's key; ValueError for a key outside the key space.

    Cached: every process parses the same few keys (a swarm has a handful per module) every
    step; a :class:`Key` is immutable, a key that does not parse is not cached."""
    return _parse_key(str(key))


@lru_cache(maxsize=1024)
def _parse_key(key: str) -> Key:
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != PREFIX or not is_id(parts[1]):
        raise ValueError(f"foreign key {key!r}")
    swarm, rest = parts[1], parts[2:]
    if rest == ["clock"]:
        return Key(swarm, CLOCK)
    if (len(rest) == 3 and rest[0] == "module" and _is_module(rest[1])
            and rest[2] in _MODULE_TOPICS):
        return Key(swarm, _MODULE_TOPICS[rest[2]], rest[1])
    if rest == ["coordinator", "event"]:
        return Key(swarm, COORDINATOR_EVENT)
    if rest == ["coordinator", "chain"]:
        return Key(swarm, CHAIN)
    if len(rest) == 3 and rest[:2] == ["coordinator", "assign"] and _is_module(rest[2]):
        return Key(swarm, ASSIGN, rest[2])
    if len(rest) == 3 and rest[:2] == ["coordinator", "resume"] and _is_module(rest[2]):
        return Key(swarm, RESUME, rest[2])
    if rest == ["recorder", "progress"]:
        return Key(swarm, PROGRESS)
    if len(rest) == 2 and rest[0] == "alive" and is_id(rest[1]):
        return Key(swarm, ALIVE, rest[1])
    raise ValueError(f"unknown key {key!r}")


class KeySpace:
    """The keys of swarm ``swarm`` (a plain key chunk; ValueError otherwise)."""

    def __init__(self, swarm: str) -> None:
        self.swarm = check_id(swarm, "swarm")
        self.root = f"{PREFIX}/{swarm}"
        self.all = f"{self.root}/**"
        """Every key of the swarm."""
        self.clock = f"{self.root}/clock"
        self.states = f"{self.root}/module/*/state"
        """Every module's state."""
        self.motions = f"{self.root}/module/*/motion"
        """Every module's motion (a driving chain's followers hear their leaders')."""
        self.telemetries = f"{self.root}/module/*/telemetry"
        """Every module's telemetry."""
        self.module_events = f"{self.root}/module/*/event"
        """Every module's events."""
        self.coordinator_all = f"{self.root}/coordinator/**"
        """Everything the coordinator publishes but the clock."""
        self.coordinator_event = f"{self.root}/coordinator/event"
        self.chain = f"{self.root}/coordinator/chain"
        self.alive_all = f"{self.root}/alive/*"
        """Every member's liveliness token."""
        self.histories = f"{self.root}/module/*/history"
        """Every module's queryable of its last motions."""
        self.resume_all = f"{self.root}/coordinator/resume/*"
        """The coordinator's queryable of every module's last state."""
        self.progress = f"{self.root}/recorder/progress"
        """How far the recorder has recorded."""

    def state(self, module: str) -> str:
        return f"{self.root}/module/{_module(module)}/state"

    def motion(self, module: str) -> str:
        return f"{self.root}/module/{_module(module)}/motion"

    def telemetry(self, module: str) -> str:
        return f"{self.root}/module/{_module(module)}/telemetry"

    def module_event(self, module: str) -> str:
        return f"{self.root}/module/{_module(module)}/event"

    def assign(self, module: str) -> str:
        return f"{self.root}/coordinator/assign/{_module(module)}"

    def resume(self, module: str) -> str:
        return f"{self.root}/coordinator/resume/{_module(module)}"

    def status(self, module: str) -> str:
        return f"{self.root}/module/{_module(module)}/status"

    def history(self, module: str) -> str:
        return f"{self.root}/module/{_module(module)}/history"

    def alive(self, member: str) -> str:
        """Liveliness token of a module, ``coordinator`` or ``recorder``."""
        return f"{self.root}/alive/{check_id(member, 'member')}"

    def parse(self, key: str) -> Key:
        """:func:`parse_key`, and ValueError for another swarm's key."""
        k = parse_key(key)
        if k.swarm != self.swarm:
            raise ValueError(f"key of swarm {k.swarm!r}, not {self.swarm!r}: {key!r}")
        return k
