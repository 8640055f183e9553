"""Every module's path as a table: ``trajectories.parquet`` in the run folder, for analysis
without the viewer (pandas, pyarrow, polars…).

One row per module per step, from the module's own messages of that step: its state (the
truth: x, y, ψ, φ, its phase and leader) and its telemetry (the command v, ω it issued). A
module that sent no telemetry for a step has NaN there. ``scenario_phase`` is the kind of the
scenario's phase under way at the row's step, from the coordinator's ``phase`` events (the step
a phase ends at and the next begins at: the next; steps before the first phase begins: the
first phase; after a phase ended and before the next began, or with no phase event heard:
"").

One table per recorder instance, named after its recording (:func:`table_for`):
``recording.rrd`` → ``trajectories.parquet``, and a recorder resumed into ``recording.N.rrd``
writes ``trajectories.N.parquet``. The recorder rewrites its table now and then while it runs
(atomically), so a recorder killed outright leaves its table of all but the last few seconds.
"""

from __future__ import annotations

import bisect
import math
import re
from dataclasses import dataclass
from pathlib import Path

from artpark_protocol.ids import COORDINATOR
from artpark_protocol.messages import Event, Header, ModuleState, PhaseRecord, Telemetry

RECORDING = re.compile(r"^recording(?:\.([1-9][0-9]{0,8}))?\.rrd$")
"""The recording files of a run: ``recording.rrd`` (the first recorder), ``recording.N.rrd``
(the N-th recorder resumed after a lost one)."""
TABLE = "trajectories{}.parquet"


def instance_of(path: Path) -> int | None:
    """N of ``recording.N.rrd`` (0 for ``recording.rrd``); None for any other name."""
    m = RECORDING.match(Path(path).name)
    if m is None:
        return None
    return int(m.group(1) or 0)


def table_for(rrd_path: Path) -> Path:
    """The trajectory table beside a recording: ``trajectories.N.parquet`` for
    ``recording.N.rrd``, ``trajectories.parquet`` for any other recording."""
    n = instance_of(rrd_path)
    return Path(rrd_path).with_name(TABLE.format(f".{n}" if n else ""))


def earlier_tables(rrd_path: Path) -> list[Path]:
    """The trajectory tables of the instances before the one recording into ``rrd_path``
    (those that exist), first first."""
    n = instance_of(rrd_path) or 0
    names = ["recording.rrd"] + [f"recording.{i}.rrd" for i in range(1, n)]
    tables = [table_for(Path(rrd_path).with_name(name)) for name in names[:n]]
    return [t for t in tables if t.is_file()]


def read_paths(tables: list[Path]) -> dict[str, list[tuple[float, float]]]:
    """Each module's P (x, y) by step from earlier trajectory tables (unreadable or missing
    tables are skipped: they only help draw the trails)."""
    import pyarrow.parquet as pq

    rows: dict[str, dict[int, tuple[float, float]]] = {}
    for path in tables:
        try:
            t = pq.read_table(path, columns=["step", "module", "x", "y"]).to_pydict()
        except (OSError, ValueError):
            continue
        for step, m, x, y in zip(t["step"], t["module"], t["x"], t["y"], strict=True):
            if math.isfinite(x) and math.isfinite(y):
                rows.setdefault(m, {})[step] = (x, y)
    return {m: [by_step[k] for k in sorted(by_step)] for m, by_step in rows.items()}


COLUMNS = ("step", "sim_time", "module", "x", "y", "psi", "phi", "v", "omega", "phase", "leader",
           "scenario_phase")
"""The table's columns, in order (angles in radians, lengths in metres, time in seconds)."""


@dataclass
class _Phase:
    """One scenario phase as the coordinator's events told it: its kind, and the steps of its
    begin and end events (None: not heard)."""

    kind: str
    begin: int | None = None
    end: int | None = None


class PhaseSteps:
    """The scenario's phases by step, from the coordinator's ``phase`` events
    (:meth:`take`); :meth:`at` the kind under way at a step."""

    def __init__(self) -> None:
        self._phases: dict[int, _Phase] = {}

    def take(self, msg: Event) -> bool:
        """Take a coordinator ``phase`` event (anything else, or data that is no phase record:
        False)."""
        if msg.module != COORDINATOR or msg.kind != "phase":
            return False
        try:
            rec = PhaseRecord.model_validate(msg.data)
        except ValueError:
            return False
        p = self._phases.setdefault(rec.index, _Phase(rec.kind))
        p.kind = rec.kind
        if rec.ok is None:
            p.begin = msg.step if p.begin is None else min(p.begin, msg.step)
        else:
            p.end = msg.step
        return True

    def kinds(self, steps: list[int]) -> list[str]:
        """The kind of the phase under way at each of ``steps``."""
        if not self._phases:
            return [""] * len(steps)
        begins, spans = [], []
        last = 0
        for index in sorted(self._phases):
            p = self._phases[index]
            begin = p.begin if p.begin is not None else last  # only its end heard
            begin = max(begin, last)
            begins.append(begin)
            spans.append(p)
            last = p.end if p.end is not None else begin
        first = min(self._phases)
        before = self._phases[first].kind if first == 0 else ""
        out = []
        for step in steps:
            i = bisect.bisect_right(begins, step) - 1
            if i < 0:
                out.append(before)
            elif spans[i].end is not None and step > spans[i].end:
                out.append("")
            else:
                out.append(spans[i].kind)
        return out


class TrajectoryTable:
    """Rows gathered from bus messages (:meth:`add`), written once (:meth:`write`)."""

    def __init__(self) -> None:
        self._states: dict[tuple[str, int], ModuleState] = {}
        self._commands: dict[tuple[str, int], tuple[float, float]] = {}
        self.phases = PhaseSteps()
        self.version = 0
        """Counts the rows taken: a writer compares it to know whether anything changed."""

    def add(self, msg: Header) -> None:
        """Take a module's state or telemetry, or a coordinator ``phase`` event (anything
        else is ignored)."""
        if isinstance(msg, ModuleState):
            self._states[(msg.module, msg.step)] = msg
            self.version += 1
        elif isinstance(msg, Telemetry):
            self._commands[(msg.module, msg.step)] = (msg.robot.v, msg.robot.omega)
            self.version += 1
        elif isinstance(msg, Event) and self.phases.take(msg):
            self.version += 1

    def __len__(self) -> int:
        return len(self._states)

    def columns(self) -> dict[str, list]:
        """The table as columns, rows ordered by step, then module id."""
        keys = sorted(self._states, key=lambda k: (k[1], k[0]))
        states = [self._states[k] for k in keys]
        none = (math.nan, math.nan)
        commands = [self._commands.get(k, none) for k in keys]
        qs = [s.q for s in states]
        steps = [k[1] for k in keys]
        return {
            "step": steps, "sim_time": [s.sim_time for s in states],
            "module": [k[0] for k in keys],
            "x": [q[0] for q in qs], "y": [q[1] for q in qs], "psi": [q[2] for q in qs],
            "phi": [q[3] for q in qs],
            "v": [c[0] for c in commands], "omega": [c[1] for c in commands],
            "phase": [s.phase for s in states], "leader": [s.leader for s in states],
            "scenario_phase": self.phases.kinds(steps),
        }

    def write(self, path: Path) -> None:
        """``path`` as Parquet (pyarrow, which rerun-sdk brings); written to a temporary name
        first, so a reader never sees half a file."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        cols = self.columns()
        types = {"step": pa.int64(), "module": pa.string(), "phase": pa.string(),
                 "leader": pa.string(), "scenario_phase": pa.string()}
        table = pa.table({c: pa.array(cols[c], type=types.get(c, pa.float64())) for c in COLUMNS})
        tmp = path.with_suffix(path.suffix + ".tmp")
        pq.write_table(table, tmp)
        tmp.replace(path)
