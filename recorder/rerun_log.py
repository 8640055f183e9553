"""The swarm's Rerun recording: bus messages in, Rerun entities out (rerun only, no zenoh).

The recorder process (:mod:`recorder.process`) decodes each bus message and hands it to
:meth:`RerunLog.on_message`, which stamps it with the message's own time (timelines
``sim_time``, a duration in seconds, and ``step``, a sequence) and logs:

=============================  ==================================================================
entity path                    what
=============================  ==================================================================
``world/<m>/front``, ``rear``  the two body outlines (closed line strips, truth)
``world/<m>/joint``            the articulation joint J
``world/<m>/couplers``         front coupler (ahead of P) and rear coupler (behind R) as bars
``world/<m>/beacons``          the three rear beacons A, B, C
``world/<m>/trail/<k>``        the path of P so far, a point every 5 mm, in pieces of 100 points
                               (the current piece grows; a full one stays: the cost of a
                               step does not grow with the run)
``world/<m>/target``           the target frame the module docks to (x and y axis arrows)
``world/<m>/rays``             bearing rays from P to the leader's beacons it sees
``world/<m>/plan``             a stage task's way: from where the module stood through its
                               via-points to the staging pose, and (``plan/pose``) the pose's
                               heading; cleared by the next task
``world/<m>/estimate``         the estimated pose (outline and heading arrow), from the
                               estimate in the target frame composed with that frame
``plots/<m>/<signal>``         e, theta1, theta2, phi (truth); v, omega, progress, resection
                               quality and position std (log10) (robot side)
``world/collisions``           every collision so far: a red point at its contact point,
                               labelled ``a/b`` (the event itself: a WARN line in ``events``)
``scenario/phase/<k>``         one bar per phase of the scenario (k = its index + 1): the value k
                               at the phase's begin event and at its end event, named
                               ``k/n kind`` (from the coordinator's ``phase`` events)
``events``, ``events/<m>``     coordinator events, module events (text log; a phase that
                               failed: WARN)
``events/recorder``            the recorder's own notes: resumed after a lost recorder, the
                               coordinator lost and back (text log, WARN)
``events/assign``              assignments (debug level)
``chain``                      modules as graph nodes, confirmed links follower → leader (each
                               chain message replaces the edges: an undock removes its link)
``config``                     the run's configuration (static text)
``world/grid``                 a faint 0.5 m grid (static)
=============================  ==================================================================

The world is 2-D in metres with y up: Rerun's 2-D views draw y down, so ``world`` carries a
static half-turn about x (a proper rotation) and the world view looks at it from ``/``.

One run, one recording: every recorder instance of a run passes the run's ``recording_id``, so
that a recorder started in place of a lost one (``resume=True``) continues the same Rerun
recording in a file of its own (``recording.1.rrd``, …): opened together they are one timeline
with a gap. Each instance logs the blueprint and the static data itself, so its file is usable
alone. :meth:`RerunLog.flush` (called a few times a second by the recorder process) bounds what
a SIGKILL can lose: the scalars and drawings queued here, plus what Rerun's batcher holds (it
writes at least every 0.2 s by default; a shorter tick made files ~30 % larger for little gain,
measured).

Per-step drawings are queued, not logged one by one: a module's states are drawn together
(:func:`recorder.geometry.drawings`, vectorised) and every entity's rows go out with
``send_columns`` (:mod:`recorder.columns`) when 64 are queued or at a flush — the same rows at
the same times as a ``log`` per step, at a fraction of the cost (measured at 16 modules: the
recorder's CPU fell from 13 to 5 ms a step). With a viewer watching (``spawn``/``connect``)
each step goes out at once.

Nothing here opens a network socket unless asked: ``spawn=True`` starts a native viewer bound to
127.0.0.1 (:mod:`recorder.viewer`), ``connect=URL`` streams to a running viewer or server.
Layout: :mod:`recorder.blueprint`; colours and widths: :mod:`recorder.style`; shapes:
:mod:`recorder.geometry`.
"""

from __future__ import annotations

import json
import math
import subprocess
import uuid
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
from pydantic import BaseModel

from artpark_core import kinematics as kin
from artpark_core.robot import RobotParams
from artpark_protocol.config import SwarmConfig
from artpark_protocol.ids import COORDINATOR
from artpark_protocol.messages import (
    Assignment,
    Chain,
    CollisionRecord,
    Event,
    ModuleState,
    PhaseRecord,
    Telemetry,
    Tick,
)
from recorder.blueprint import SIGNALS, default_blueprint
from recorder.columns import Rows, TimeIndex
from recorder.geometry import (
    Trail,
    all_finite,
    bearing_rays,
    drawings,
    frame_arrows,
    grid_lines,
    scenario_points,
)
from recorder.style import (
    BEACON,
    COLLISION,
    EVENT_LEVELS,
    GRID,
    Colour,
    colour_for_unknown,
    lighter,
    module_colour,
    pts,
)
from recorder.viewer import VIEWER_PORT, check_url, spawn_viewer


def _log10_or_nan(x: float) -> float:
    return math.log10(x) if x > 0 else math.nan


PLOT_TRANSFORMS = {"resection_quality": _log10_or_nan, "position_std": _log10_or_nan}
"""Series plotted through a function: both span decades."""

FLIP_Y = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
"""Half-turn about x: shows the y-up world in Rerun's y-down 2-D view."""
NOTHING = np.empty((0, 2))
"""No instances: a drawing cleared (:meth:`RerunLog._clear`)."""
TRUTH_SIGNALS = frozenset({"e", "theta1", "theta2", "phi"})
"""The series taken from the world side's view (the rest: the robot side's)."""


def format_event(ev: Event) -> str:
    """One line for the text log: ``kind: text`` for the coordinator, ``module kind: text`` for a
    module (the data as JSON when there is no text)."""
    text = ev.text
    if not text and ev.data:
        text = json.dumps(ev.data, sort_keys=True, default=str)
    lead = [w.strip(":,") for w in text.split()[:2]]
    head = [] if ev.module == COORDINATOR or ev.module in lead else [ev.module]
    if ev.kind not in lead:  # "done: assembled" needs no second "done"
        head.append(ev.kind)
    if not head:
        return text
    return f"{' '.join(head)}: {text}" if text else " ".join(head)


MAX_TIMELINE = 2**63 - 1
"""Rerun timelines are 64-bit signed: a sequence up to this, a duration up to this many ns."""


def stampable(msg: BaseModel) -> bool:
    """True when the message's ``step`` and ``sim_time`` fit Rerun's timelines."""
    step, t = getattr(msg, "step", None), getattr(msg, "sim_time", None)
    return (isinstance(step, int) and 0 <= step <= MAX_TIMELINE and isinstance(t, float)
            and math.isfinite(t) and 0 <= t * 1e9 <= MAX_TIMELINE)


# ---------------------------------------------------------------------------------------------
# viewer


class RerunLog:
    """Writes one swarm run to ``rrd_path`` (and optionally a viewer), from bus messages.

    Tolerant by design: a payload of an unknown type, from another swarm, with a time Rerun's
    timelines cannot hold (:func:`stampable`), or with non-finite numbers is counted in
    :attr:`counts` and skipped (for NaN: only the affected drawing). The recorder process checks
    every message for sense before it gets here (:mod:`artpark_protocol.checks`); this is the
    last line, for any other caller.
    """

    def __init__(
        self,
        config: SwarmConfig,
        rrd_path: Path,
        *,
        spawn: bool = False,
        connect: str | None = None,
        application_id: str = "artpark-swarm",
        viewer_port: int = VIEWER_PORT,
        viewer_memory_limit: str = "75%",
        recording_id: str | None = None,
        resume: bool = False,
    ) -> None:
        self.config = config
        self.recording_id = recording_id or str(uuid.uuid4())
        self.resume = resume
        self.rrd_path = Path(rrd_path)
        self.counts: Counter[str] = Counter()
        self.viewer: subprocess.Popen[bytes] | None = None
        self._closed = False
        self._index = {m.id: i for i, m in enumerate(config.modules)}
        self._colours = {m.id: module_colour(i) for i, m in enumerate(config.modules)}
        self._states: dict[str, ModuleState] = {}
        self._drawn_q: dict[str, tuple[float, ...]] = {}
        self._targets: dict[str, tuple[Any, ...] | None] = {}
        self._trails: dict[str, Trail] = {}
        self._seeded: set[str] = set()
        """modules whose trail was seeded (:meth:`seed_trails`) and is not drawn yet"""
        self._phases: dict[str, str] = {}
        self._chain: Chain | None = None
        self._drawn: dict[str, Rows] = {}
        """the drawings that are shown now (a later :meth:`_clear` removes them)"""
        self._rows: dict[str, Rows] = {}
        self._poses: dict[str, tuple[list[int], list[float], list[np.ndarray]]] = {}
        """each module's states not drawn yet (:meth:`_send_poses`): steps, sim times, q"""
        self._clock: tuple[int, float] | None = None
        """the stream's time as last set (:meth:`_log`)"""
        self._now = (0, 0.0)
        """the step and sim time of the message being logged"""
        self._styled: set[str] = set()
        self._series: dict[str, tuple[list[int], list[float], list[float]]] = {}
        self._series_batch = 8 if (spawn or connect) else 256
        self._rows_batch = 1 if (spawn or connect) else 64
        """drawings queued per entity before they go out (a viewer watching: each step)"""
        self._assigned: dict[str, str | None] = {}
        self._collisions: list[CollisionRecord] = []
        self._phase_bars: set[str] = set()
        """the ``scenario/phase/<k>`` series styled so far"""

        self.rrd_path.parent.mkdir(parents=True, exist_ok=True)
        sinks: list[Any] = []
        if spawn and connect:
            raise ValueError("--spawn and --connect exclude each other")
        if connect:
            sinks.append(rr.GrpcSink(check_url(connect)))
        if spawn:
            self.viewer = spawn_viewer(viewer_port, memory_limit=viewer_memory_limit,
                                       log_path=self.rrd_path.with_name("viewer.log"))
            sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{viewer_port}/proxy"))
        sinks.insert(0, rr.FileSink(self.rrd_path))

        self.stream = rr.RecordingStream(application_id, recording_id=self.recording_id)
        self.stream.set_log_time_enabled(False)  # only the simulation's own timelines
        self.stream.set_log_tick_enabled(False)
        self.stream.set_sinks(*sinks)
        self.stream.send_recording_name(f"{config.swarm}")
        self.stream.send_blueprint(default_blueprint(config))
        self._log_static()

    # -- public ---------------------------------------------------------------------------------

    def on_message(self, payload: BaseModel) -> None:
        """Log one decoded bus message, stamped with its own time, dispatched by its type."""
        if self._closed:
            self.counts["after_close"] += 1
            return
        handler = self._handlers.get(type(payload))
        if handler is None:
            self.counts["ignored"] += 1
            return
        if getattr(payload, "swarm", self.config.swarm) != self.config.swarm:
            self.counts["foreign"] += 1
            return
        if not stampable(payload):
            self.counts["unstampable"] += 1
            return
        self._stamp(payload)
        handler(self, payload)
        self.counts[type(payload).__name__] += 1

    def note(self, step: int, sim_time: float, text: str, *, error: bool = False) -> None:
        """A line of the recorder's own into ``events/recorder`` at ``step`` (WARN; ERROR with
        ``error``): a gap in the recording and why."""
        if self._closed:
            return
        self._now = (int(step), float(sim_time))
        level = rr.TextLogLevel.ERROR if error else rr.TextLogLevel.WARN
        self._log("events/recorder", rr.TextLog(text, level=level))
        self.counts["note"] += 1

    def seed_trails(self, paths: dict[str, list[tuple[float, float]]]) -> None:
        """Start each module's trail from its path so far (a resumed recorder: the earlier
        instances' trajectory tables), so that the trail drawn after the gap is the whole path."""
        for m, points in paths.items():
            trail = self._trails.setdefault(m, Trail())
            for x, y in points:
                trail.add(x, y)
            self._seeded.add(m)

    def flush(self) -> None:
        """Send what is queued (the scalar columns) and start a flush of Rerun's batcher without
        waiting for it: after this, a SIGKILL loses only what comes next."""
        if self._closed:
            return
        self._flush_queues()
        self.stream.flush(timeout_sec=0.0)

    def close(self) -> None:
        """Flush and finish the file (footer written). Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._flush_queues()
            self.stream.flush(timeout_sec=10.0)
        finally:
            self.stream.disconnect()

    def __enter__(self) -> RerunLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- helpers --------------------------------------------------------------------------------

    def colour(self, module_id: str) -> Colour:
        c = self._colours.get(module_id)
        if c is None:
            c = self._colours[module_id] = colour_for_unknown(module_id)
        return c

    def robot(self, module_id: str | None) -> RobotParams:
        if module_id is not None and module_id in self._index:
            return self.config.robot_for(module_id)
        return self.config.robot

    def _log(self, path: str, *entity: Any, static: bool = False) -> None:
        if not static and self._clock != self._now:
            self._clock = step, sim_time = self._now
            self.stream.set_time("step", sequence=step)
            self.stream.set_time("sim_time", duration=sim_time)
        self.stream.log(path, *entity, static=static)

    def _row(self, path: str, archetype: Any, **arrays: np.ndarray) -> Rows:
        """Queue one drawing of ``path`` at the current message's time: ``arrays`` are the
        archetype's fields, one entry per instance (:class:`~recorder.columns.Rows`)."""
        rows = self._rows.get(path)
        if rows is None:
            rows = self._rows[path] = Rows(archetype, tuple(arrays))
        rows.add(*self._now, **arrays)
        if len(rows) >= self._rows_batch:
            rows.send(self.stream, path, TimeIndex())
        return rows

    def _draw(self, path: str, archetype: Any, **arrays: np.ndarray) -> None:
        """:meth:`_row`; a later :meth:`_clear` of ``path`` draws it with no instances (which
        leaves the static style in place, unlike ``rr.Clear``)."""
        self._drawn[path] = self._row(path, archetype, **arrays)

    def _clear(self, path: str) -> None:
        """Remove what :meth:`_draw` put at ``path``, once."""
        rows = self._drawn.pop(path, None)
        if rows is not None:
            self._row(path, rows.archetype, **{f: NOTHING for f in rows.fields})

    def _push(self, path: str, step: int, sim_time: float, value: float) -> None:
        """Queue one scalar; queues go out as columns (far cheaper than one log per value)."""
        steps, times, values = self._series.setdefault(path, ([], [], []))
        steps.append(step)
        times.append(sim_time)
        values.append(value)
        if len(steps) >= self._series_batch:
            self._flush_series(path)

    def _flush_series(self, path: str | None = None, index: TimeIndex | None = None) -> None:
        """Send the queued scalars of ``path`` (all paths when None)."""
        index = index or TimeIndex()
        for p in [path] if path is not None else list(self._series):
            steps, times, values = self._series.pop(p, ([], [], []))
            if steps:
                self.stream.send_columns(p, indexes=index.of(steps, times),
                                         columns=rr.Scalars.columns(scalars=np.asarray(values)))

    def _flush_queues(self) -> None:
        """Send every queued scalar, pose and drawing; those queued at the same steps share
        their time columns."""
        index = TimeIndex()
        self._flush_series(index=index)
        for m in list(self._poses):
            self._send_poses(m, index)
        for path, rows in self._rows.items():
            rows.send(self.stream, path, index)

    def _send_poses(self, m: str, index: TimeIndex) -> None:
        """Draw the queued states of module ``m`` (:func:`~recorder.geometry.drawings`, all at
        once) and send them: outlines, joint, couplers, beacons, a row per state."""
        steps, times, qs = self._poses.pop(m, ([], [], []))
        if not steps:
            return
        d = drawings(np.array(qs), self.robot(m))
        k, base, time_columns = len(steps), f"world/{m}", index.of(steps, times)
        strips, points = rr.LineStrips2D.columns, rr.Points2D.columns
        for part, columns in (("front", strips(strips=d.front).partition([1] * k)),
                              ("rear", strips(strips=d.rear).partition([1] * k)),
                              ("joint", points(positions=d.joint).partition([1] * k)),
                              ("couplers", strips(strips=d.couplers.reshape(-1, 2, 2))
                               .partition([2] * k)),
                              ("beacons", points(positions=d.beacons.reshape(-1, 2))
                               .partition([3] * k))):
            self.stream.send_columns(f"{base}/{part}", indexes=time_columns, columns=columns)

    def _trail_style(self, m: str) -> Any:
        return rr.LineStrips2D.from_fields(colors=[lighter(self.colour(m), 0.4)],
                                           radii=pts(0.75))

    def _style(self, m: str) -> None:
        """Colours, widths and labels of one module's entities, logged once as static data;
        the per-step logs then carry geometry only."""
        if m in self._styled:
            return
        self._styled.add(m)
        c = self.colour(m)
        base = f"world/{m}"
        strips = rr.LineStrips2D.from_fields
        styles = {
            "front": strips(colors=[c], radii=pts(1.0), labels=[m], show_labels=True),
            "rear": strips(colors=[c], radii=pts(1.0)),
            "joint": rr.Points2D.from_fields(colors=[c], radii=pts(2.5)),
            "couplers": strips(colors=[lighter(c, 0.3)], radii=pts(1.5)),
            "beacons": rr.Points2D.from_fields(colors=[BEACON], radii=pts(2.5)),
            "target": rr.Arrows2D.from_fields(colors=[c], radii=pts(1.25)),
            "estimate": strips(colors=[lighter(c, 0.6)], radii=pts(0.75)),
            "estimate/heading": rr.Arrows2D.from_fields(colors=[lighter(c, 0.6)],
                                                        radii=pts(0.75)),
            "rays": strips(colors=[(*BEACON, 150)], radii=pts(0.6)),
            "plan": strips(colors=[lighter(c, 0.45)], radii=pts(0.75)),
            "plan/pose": rr.Arrows2D.from_fields(colors=[lighter(c, 0.45)], radii=pts(1.25)),
        }
        for part, style in styles.items():
            self._log(f"{base}/{part}", style, static=True)
        for sig, title in SIGNALS:
            self._log(f"plots/{m}/{sig}",
                      rr.SeriesLines(colors=[c], names=[f"{m} {title}"], widths=[1.5]),
                      static=True)

    def _stamp(self, msg: BaseModel) -> None:
        """The message's time for what it draws (the stream's clock is set when it is used)."""
        self._now = (int(msg.step), float(msg.sim_time))  # type: ignore[attr-defined]

    def _log_static(self) -> None:
        self._log("world", rr.Transform3D(mat3x3=FLIP_Y), static=True)
        reach = [(m.x, m.y) for m in self.config.modules] + scenario_points(self.config)
        xs, ys = [x for x, _ in reach], [y for _, y in reach]
        grid = grid_lines([min(xs) - 1, max(xs) + 1], [min(ys) - 1, max(ys) + 1])
        self._log("world/grid", rr.LineStrips2D(grid, colors=[GRID], radii=pts(0.5),
                                                draw_order=1.0), static=True)
        self._log("world/collisions", rr.Points2D.from_fields(
            colors=[COLLISION], radii=pts(5.0), show_labels=True), static=True)
        for m in self.config.modules:
            self._style(m.id)
        text = f"# {self.config.swarm}\n\n```json\n{self.config.model_dump_json(indent=2)}\n```\n"
        self._log("config", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)
        if self.resume:  # the nodes come with the first state (its phase) after the gap
            return
        # not static: static data would hide every later update of the nodes
        self._now = (0, 0.0)
        self._log_chain_nodes()

    # -- handlers -------------------------------------------------------------------------------

    def _on_tick(self, msg: Tick) -> None:
        """Ticks only move time; nothing is drawn."""

    def _on_state(self, msg: ModuleState) -> None:
        m = msg.module
        self._style(m)
        self._states[m] = msg
        if self._phases.get(m) != msg.phase:
            self._phases[m] = msg.phase
            self._log_chain_nodes()
        if not all_finite(msg.q):
            self.counts["nan_state"] += 1
            return
        q = np.asarray(msg.q, dtype=float)
        qkey = tuple(np.round(q, 9))
        if self._drawn_q.get(m) == qkey:  # parked modules cost nothing
            return
        self._drawn_q[m] = qkey
        poses = self._poses.setdefault(m, ([], [], []))
        for queue, value in zip(poses, (*self._now, q), strict=True):
            queue.append(value)
        if len(poses[0]) >= self._rows_batch:
            self._send_poses(m, TimeIndex())
        trail = self._trails.setdefault(m, Trail())
        if trail.add(float(q[0]), float(q[1])) or m in self._seeded:
            self._seeded.discard(m)  # (a seeded trail is drawn with the first state)
            self._draw_trail(m, trail)

    def _draw_trail(self, m: str, trail: Trail) -> None:
        """The trail's full pieces not drawn yet, for good, and its current piece."""
        for index, points in trail.take_done():
            self._trail_piece(m, index, points)
        if len(trail.points) >= 2:
            self._trail_piece(m, trail.index, trail.points.copy())

    def _trail_piece(self, m: str, index: int, points: np.ndarray) -> None:
        path = f"world/{m}/trail/{index}"
        if path not in self._rows:  # a new piece: its style, once
            self._log(path, self._trail_style(m), static=True)
        self._row(path, rr.LineStrips2D, strips=points[None])

    def _on_telemetry(self, msg: Telemetry) -> None:
        m = msg.module
        self._style(m)
        for sig, _ in SIGNALS:
            value = getattr(msg.truth, sig) if sig in TRUTH_SIGNALS else getattr(msg.robot, sig)
            if sig in PLOT_TRANSFORMS and math.isfinite(value):
                value = PLOT_TRANSFORMS[sig](value)
            if math.isfinite(value):
                self._push(f"plots/{m}/{sig}", msg.step, msg.sim_time, value)
            else:
                self.counts["nan_scalar"] += 1
        if math.isfinite(msg.truth.coupler_angle):  # driving docked in a chain
            self._push(f"plots/{m}/coupler_angle", msg.step, msg.sim_time,
                       msg.truth.coupler_angle)
        tf = msg.truth.target_frame
        frame = np.asarray(tf, dtype=float) if all_finite(tf) else None
        self._draw_target(m, frame)
        self._draw_estimate(m, frame, msg.robot.estimate)
        self._draw_rays(m, frame, msg.robot.bearings)

    def _draw_target(self, m: str, frame: np.ndarray | None) -> None:
        """The target frame's axes, re-logged only when the frame changes."""
        key = None if frame is None else tuple(np.round(frame, 9))
        if self._targets.get(m, "unset") == key:
            return
        self._targets[m] = key
        path = f"world/{m}/target"
        if frame is None:
            self._clear(path)
            return
        origins, vectors = frame_arrows(frame, 0.06)
        self._draw(path, rr.Arrows2D, origins=origins, vectors=vectors)

    def _draw_estimate(
        self, m: str, frame: np.ndarray | None, estimate: Sequence[float] | None
    ) -> None:
        """The estimated pose (given in the target frame) composed into the world: outline and
        heading arrow, drawn lighter than the truth."""
        path = f"world/{m}/estimate"
        if frame is None or not all_finite(estimate):
            if estimate is not None:
                self.counts["nan_estimate"] += 1
            self._clear(path)
            self._clear(f"{path}/heading")
            return
        est = np.asarray(estimate, dtype=float)
        pose = kin.compose(frame, est[:3])
        d = drawings(np.array([pose[0], pose[1], pose[2], est[3]]), self.robot(m))
        origins, vectors = frame_arrows(pose, 0.05)
        self._draw(path, rr.LineStrips2D, strips=np.concatenate([d.front, d.rear]))
        self._draw(f"{path}/heading", rr.Arrows2D, origins=origins[:1], vectors=vectors[:1])

    def _draw_rays(
        self, m: str, frame: np.ndarray | None, bearings: Sequence[float] | None
    ) -> None:
        """Bearing rays from the module's true P (its latest state) towards its leader's
        beacons; each ends at the distance of its beacon when the target frame is known."""
        path = f"world/{m}/rays"
        state = self._states.get(m)
        if bearings is None or state is None or not all_finite(state.q):
            self._clear(path)
            return
        q = np.asarray(state.q, dtype=float)
        beacons = None
        if frame is not None:
            local = kin.beacons_in_target(self.robot(self._leader_of(m)), self.robot(m))
            beacons = kin.transform_points(frame, local)
        rays = bearing_rays(q[:2], float(q[2]), bearings, beacons)
        if not rays:
            self._clear(path)
            return
        self._draw(path, rr.LineStrips2D, strips=np.stack(rays))

    def _on_event(self, msg: Event) -> None:
        sender = msg.module
        level = EVENT_LEVELS.get(msg.kind, rr.TextLogLevel.INFO)
        if sender == COORDINATOR:
            if msg.kind == "phase" and msg.data.get("ok") is False:
                level = rr.TextLogLevel.WARN
            self._log("events", rr.TextLog(format_event(msg), level=level))
            if msg.kind == "collision":
                self._draw_collision(msg)
            elif msg.kind == "phase":
                self._draw_phase(msg)
        else:
            self._log(f"events/{sender}",
                      rr.TextLog(format_event(msg), level=level, color=self.colour(sender)))

    def _draw_collision(self, msg: Event) -> None:
        """Add the event's contact point to ``world/collisions`` (all collisions so far)."""
        try:
            c = CollisionRecord.model_validate(msg.data)
        except ValueError:
            self.counts["bad_collision"] += 1
            return
        if len(c.where) != 2 or not all_finite(c.where):
            self.counts["nan"] += 1
            return
        self._collisions.append(c)
        self._log("world/collisions", rr.Points2D.from_fields(
            positions=[x.where for x in self._collisions],
            labels=[f"{x.a}/{x.b}" for x in self._collisions]))

    def _draw_phase(self, msg: Event) -> None:
        """A point of the phase's bar ``scenario/phase/<k>`` (k = index + 1) at the event's
        time: its begin event starts the bar, its end event ends it."""
        try:
            rec = PhaseRecord.model_validate(msg.data)
        except ValueError:
            self.counts["bad_phase"] += 1
            return
        k = rec.index + 1
        path = f"scenario/phase/{k}"
        if path not in self._phase_bars:  # its name and colour, once
            self._phase_bars.add(path)
            self._log(path, rr.SeriesLines(colors=[module_colour(rec.index)],
                                           names=[f"{k}/{len(self.config.phases())} {rec.kind}"],
                                           widths=[6.0]), static=True)
        self._push(path, msg.step, msg.sim_time, float(k))

    def _on_assignment(self, msg: Assignment) -> None:
        module = msg.to
        if module in self._index:
            self._assigned[module] = msg.leader
            self._draw_plan(module, msg)
        text = f"assign {module}: {msg.task}" + (f" → {msg.leader}" if msg.leader else "")
        self._log("events/assign", rr.TextLog(text, level=rr.TextLogLevel.DEBUG))

    def _draw_plan(self, m: str, msg: Assignment) -> None:
        """A stage task's way: from where the module stands through its via-points to the
        staging pose, and that pose's heading; any other task clears it."""
        path = f"world/{m}/plan"
        if msg.task != "stage" or msg.pose is None or not all_finite(msg.pose):
            self._clear(path)
            self._clear(f"{path}/pose")
            return
        state = self._states.get(m)
        start = [state.q[:2]] if state is not None and all_finite(state.q) else []
        way = np.array([*start, *(v[:2] for v in msg.via if all_finite(v)), msg.pose[:2]],
                       dtype=float)
        origins, vectors = frame_arrows(np.asarray(msg.pose, dtype=float), 0.12)
        self._draw(path, rr.LineStrips2D, strips=way[None, :, :])
        self._draw(f"{path}/pose", rr.Arrows2D, origins=origins[:1], vectors=vectors[:1])

    def _on_chain(self, msg: Chain) -> None:
        self._chain = msg
        self._log_chain_nodes()
        self._log("chain", rr.GraphEdges([list(link) for link in msg.links],
                                         graph_type=rr.GraphType.Directed))

    # -- chain ----------------------------------------------------------------------------------

    def _leader_of(self, module_id: str) -> str | None:
        """The module's leader: from its latest state, else from its latest assignment."""
        state = self._states.get(module_id)
        if state is not None and state.leader is not None:
            return state.leader
        return self._assigned.get(module_id)

    def _log_chain_nodes(self) -> None:
        """Every module as a node, laid out along the planned order (head left)."""
        ids = list(self._index)
        order = list(self._chain.order) if self._chain and self._chain.order else ids
        ids = order + [m for m in ids if m not in order]
        head = self._chain.head if self._chain else None
        labels = []
        for m in ids:
            tag = " (head)" if m == head else ""
            phase = self._phases.get(m)
            labels.append(f"{m}{tag}" + (f": {phase}" if phase else ""))
        self._log("chain", rr.GraphNodes(
            ids, positions=[[120.0 * i, 0.0] for i in range(len(ids))],
            colors=[self.colour(m) for m in ids], labels=labels, show_labels=True,
            radii=[12.0]))

    _handlers: dict[type, Any] = {
        Tick: _on_tick,
        ModuleState: _on_state,
        Telemetry: _on_telemetry,
        Event: _on_event,
        Assignment: _on_assignment,
        Chain: _on_chain,
    }
