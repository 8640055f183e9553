"""Per-step drawings queued and sent to Rerun as columns (rerun only).

Logging one entity per step costs Rerun's Python layer ~0.1 ms a call; a swarm of N modules
draws ~8 entities each per step. :class:`Rows` keeps one entity's drawings — each a row of
instances at its own step and sim time — and :meth:`Rows.send` hands them to
``RecordingStream.send_columns`` in one call; :class:`TimeIndex` lets every entity queued over
the same steps share one pair of time columns. What is stored is the same as one ``log`` per
step: a row of n instances at that time (n = 0: the drawing is cleared, its static style
stays).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import rerun as rr


class TimeIndex:
    """The ``step`` and ``sim_time`` columns of one flush, shared by the entities queued at the
    same steps (in a lockstep run: all of them)."""

    def __init__(self) -> None:
        self._made: dict[tuple[int, ...], tuple[list[float], list[rr.TimeColumn]]] = {}

    def of(self, steps: list[int], times: list[float]) -> list[rr.TimeColumn]:
        made = self._made.get(key := tuple(steps))
        if made is None or made[0] != times:
            made = self._made[key] = (times, [rr.TimeColumn("step", sequence=steps),
                                              rr.TimeColumn("sim_time", duration=times)])
        return made[1]


class Rows:
    """The queued drawings of one entity: an archetype (e.g. ``rr.LineStrips2D``) and the
    fields each row gives, as arrays with one entry per instance — strips (n, points, 2),
    positions (n, 2), origins and vectors (n, 2)."""

    def __init__(self, archetype: Any, fields: tuple[str, ...]) -> None:
        self.archetype = archetype
        self.fields = fields
        self.steps: list[int] = []
        self.times: list[float] = []
        self.lengths: list[int] = []
        self.data: dict[str, list[np.ndarray]] = {f: [] for f in fields}

    def __len__(self) -> int:
        return len(self.steps)

    def add(self, step: int, sim_time: float, **arrays: np.ndarray) -> None:
        """One row at ``step``; every field's array has the row's instances along axis 0 (all
        the same count; empty arrays: a cleared drawing)."""
        counts = {f: len(arrays[f]) for f in self.fields}
        n = counts[self.fields[0]]
        for f, count in counts.items():
            if count != n:
                raise ValueError(f"{f}: {count} instances, {self.fields[0]} has {n}")
        if n:
            for f in self.fields:
                self.data[f].append(arrays[f])
        self.steps.append(step)
        self.times.append(sim_time)
        self.lengths.append(n)

    def send(self, stream: rr.RecordingStream, path: str, index: TimeIndex) -> None:
        """Send the queued rows to ``path`` and start a new queue."""
        if not self.steps:
            return
        fields = {f: _joined(parts) for f, parts in self.data.items()}
        stream.send_columns(path, indexes=index.of(self.steps, self.times),
                            columns=self.archetype.columns(**fields).partition(self.lengths))
        self.steps, self.times, self.lengths = [], [], []
        self.data = {f: [] for f in self.fields}


def _joined(parts: list[np.ndarray]) -> Any:
    """The rows' instances as one array (Rerun's fast path) when their shapes allow it, else a
    list of the instances (strips of different lengths)."""
    if not parts:
        return []
    if all(p.shape[1:] == parts[0].shape[1:] for p in parts):
        return np.concatenate(parts)
    return [inst for p in parts for inst in p]
