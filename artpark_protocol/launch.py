"""What the supervisor hands each process it starts: one JSON file, the process's only argument.

``up`` writes ``RUN/launch/<name>.json`` for every child and starts it as
``python -m <package> RUN/launch/<name>.json``; the file names the swarm config and whatever
that one process needs beyond it (which module it is, where to record). The processes define
no command-line flags of their own: :func:`process_entry` reads the file, loads the config and
calls the process's ``main``. The command-line interface (``artpark-swarm``) builds the same
specs from its flags when it runs a process itself (``artpark-swarm module``).
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from artpark_protocol.config import SwarmConfig, first_error, load_config, read_small_file
from artpark_protocol.errors import UserError
from artpark_protocol.ids import ID_PATTERN
from artpark_protocol.runtime import setup_logging

LEAVE_TIMEOUT = 10.0
"""Wall seconds the coordinator, after ``done``, waits for the others to leave (its
supervisor gives it that and more to exit before it takes it for hung)."""


class _Launch(BaseModel):
    model_config = ConfigDict(extra="forbid")

    config: Path = Field(description="the swarm config file (YAML or JSON)")
    connect: list[str] | None = Field(None, description="hub endpoints (default: the config's)")
    credentials: Path | None = Field(None, description="this process's credentials file")


class CoordinatorLaunch(_Launch):
    role: Literal["coordinator"] = "coordinator"
    dictionary: Path | None = Field(None, description="every member's user:password (the hub)")
    wait_for_launcher: bool = Field(False, description="wait for the launcher's liveliness "
                                                       "token too before the first step")
    resume: bool = Field(False, description="take over a run under way (this coordinator "
                                            "replaces a lost one)")


class RecorderLaunch(_Launch):
    role: Literal["recorder"] = "recorder"
    rrd: Path = Field(description="the recording file to write")
    spawn: bool = Field(False, description="also show the run in a spawned Rerun viewer")
    viewer_url: str | None = Field(None, description="also stream to the viewer at this URL")
    recording_id: str | None = Field(
        None, pattern=ID_PATTERN,
        description="the run's Rerun recording id, shared by every recorder instance of the "
                    "run so that their files open as one recording (None: a fresh one)")
    resume: bool = Field(
        False, description="this instance replaces a lost recorder: it takes the first tick it "
                           "hears at whatever step, marks the gap in the recording and logs the "
                           "static data again (needs recording_id)")

    @model_validator(mode="after")
    def _resume_needs_the_id(self) -> RecorderLaunch:
        if self.resume and self.recording_id is None:
            raise ValueError("resume: a resumed recorder needs the run's recording_id")
        return self


class ModuleLaunch(_Launch):
    role: Literal["module"] = "module"
    module: str = Field(pattern=ID_PATTERN, description="which module of the config")


Launch = CoordinatorLaunch | RecorderLaunch | ModuleLaunch
L = TypeVar("L", CoordinatorLaunch, RecorderLaunch, ModuleLaunch)


def write_launch(path: Path, spec: Launch) -> None:
    """Write ``spec`` to ``path`` (the folder must exist)."""
    path.write_text(spec.model_dump_json(indent=2) + "\n")


def read_launch(path: Path, cls: type[L]) -> L:
    """The spec in ``path``; a one-line UserError naming the file otherwise."""
    text = read_small_file(Path(path))  # a regular file, not too large: else one line
    try:
        return cls.model_validate_json(text)
    except ValidationError as exc:
        raise UserError(f"{path}: {first_error(exc)}") from None


def with_access(config: SwarmConfig, spec: Launch) -> SwarmConfig:
    """``config`` with this process's own way onto the bus: its credentials (the hub: the
    dictionary of everyone's)."""
    update = {"credentials": spec.credentials}
    if isinstance(spec, CoordinatorLaunch):
        update["dictionary"] = spec.dictionary
    return config.model_copy(update={"zenoh": config.zenoh.model_copy(update=update)})


def process_entry(name: str, cls: type[L], main: Callable[[L, SwarmConfig, logging.Logger], int],
                  argv: list[str] | None = None) -> int:
    """``python -m <name> LAUNCH.json``: read the spec and its config, run ``main``; the exit code
    (2 with one line on stderr for a bad argument, spec or config)."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1 or args[0].startswith("-"):
        sys.stderr.write(f"usage: python -m {name} LAUNCH.json (written by 'artpark-swarm up')\n")
        return 2
    try:
        spec = read_launch(Path(args[0]), cls)
        config = with_access(load_config(spec.config), spec)
    except UserError as exc:
        sys.stderr.write(f"{name}: error: {exc}\n")
        return 2
    label = getattr(spec, "module", None) or spec.role
    try:
        return main(spec, config, setup_logging(label))
    except UserError as exc:
        sys.stderr.write(f"{name}: error: {exc}\n")
        return 2
