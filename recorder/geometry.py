"""What the recording draws, as plain geometry (numpy, no rerun): outlines, couplers, frames,
bearing rays, the world's bounds and grid, thinned trails."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from artpark_core import kinematics as kin
from artpark_core.robot import RobotParams
from artpark_protocol.config import (
    AssemblePhase,
    DispersePhase,
    DrivePhase,
    SplitPhase,
    SwarmConfig,
)

TRAIL_SPACING = 0.005
"""A trail point is added once P moved this far from the last one [m]."""
TRAIL_PIECE = 100
"""Points in one piece of a trail (:class:`Trail`); a full piece is drawn for good."""
RAY_DEFAULT = 0.5
"""Length of a bearing ray when the beacon's position is unknown [m]."""
GRID_SPACING = 0.5
"""Spacing of the faint metric grid drawn under the world [m] ..."""
GRID_MAX_LINES = 200
"""... made 10x coarser while one axis would need more lines than this (a wide world)."""


def all_finite(values: Sequence[float] | np.ndarray | None) -> bool:
    """True when ``values`` is given and holds only finite numbers."""
    return values is not None and bool(np.all(np.isfinite(np.asarray(values, dtype=float))))


def closed(corners: np.ndarray) -> np.ndarray:
    """A closed strip (M + 1, 2) from polygon corners (M, 2)."""
    return np.vstack([corners, corners[:1]])


class Drawings(NamedTuple):
    """What a module's truth looks like at K states, for the world view: front and rear outlines
    (K, 5, 2) (closed), the joint J (K, 2), the two coupler bars P → front tip and R → rear tip
    (K, 2, 2, 2), the three rear beacons (K, 3, 2)."""

    front: np.ndarray
    rear: np.ndarray
    joint: np.ndarray
    couplers: np.ndarray
    beacons: np.ndarray


def placed(frames: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Points (M, 2) given in each of K frames (K, 3) → world (K, M, 2)."""
    c, s = np.cos(frames[:, 2:3]), np.sin(frames[:, 2:3])
    x, y = local[:, 0], local[:, 1]
    return np.stack([frames[:, 0:1] + c * x - s * y, frames[:, 1:2] + s * x + c * y], axis=-1)


def drawings(qs: np.ndarray, params: RobotParams) -> Drawings:
    """:class:`Drawings` of one module at states qs (K, 4) (or one state (4,): K = 1), all at
    once: the recorder queues a module's states and draws them together. The outlines are
    :func:`artpark_core.kinematics.outlines`, closed."""
    qs = np.asarray(qs, dtype=float).reshape(-1, 4)
    rear = kin.rear_frame(qs, params)
    front_local, rear_local = kin.body_boxes_local(params)
    bars = np.stack([np.stack([qs[:, :2], kin.front_coupler(qs, params)], axis=1),
                     np.stack([rear[:, :2], kin.rear_coupler(qs, params)], axis=1)], axis=1)
    return Drawings(placed(qs[:, :3], closed(front_local)), placed(rear, closed(rear_local)),
                    kin.joint(qs, params), bars, placed(rear, params.beacons_array()))


def frame_arrows(frame: np.ndarray, length: float) -> tuple[np.ndarray, np.ndarray]:
    """(origins (2, 2), vectors (2, 2)): a planar frame's x axis (``length``) and y axis."""
    c, s = math.cos(frame[2]), math.sin(frame[2])
    origins = np.array([frame[:2], frame[:2]], dtype=float)
    vectors = np.array([[c * length, s * length], [-s * length / 2, c * length / 2]])
    return origins, vectors


def bearing_rays(
    p: np.ndarray, psi: float, bearings: Sequence[float], beacons: np.ndarray | None
) -> list[np.ndarray]:
    """Segments (2, 2) from P along each finite bearing (relative to ψ, CCW, DESIGN §4).

    A ray is as long as the distance from P to its beacon (``beacons`` (3, 2) world) when that
    is known, so a noisy bearing shows as a ray ending beside its beacon.
    """
    rays = []
    for i, b in enumerate(bearings):
        if not math.isfinite(b):
            continue
        length = RAY_DEFAULT
        if beacons is not None and all_finite(beacons[i]):
            length = float(np.hypot(*(beacons[i] - p)))
        a = psi + b
        rays.append(np.stack([p, p + length * np.array([math.cos(a), math.sin(a)])]))
    return rays


def world_bounds(config: SwarmConfig, margin: float = 0.4) -> tuple[list[float], list[float]]:
    """x and y ranges [m] that frame every module's start — and where a scenario sends them
    (:func:`scenario_points`) — with ``margin`` around them."""
    pts = [(m.x, m.y) for m in config.modules] + scenario_points(config)
    xs = [x for x, _ in pts]
    ys = [y for _, y in pts]
    x0, x1 = min(xs) - margin, max(xs) + margin
    y0, y1 = min(ys) - margin, max(ys) + margin
    # keep roughly the view's aspect (~1.1 wide : 1 high) so neither axis is squeezed
    w, h = x1 - x0, y1 - y0
    if w < 1.1 * h:
        x0, x1 = x0 - (1.1 * h - w) / 2, x1 + (1.1 * h - w) / 2
    else:
        y0, y1 = y0 - (w / 1.1 - h) / 2, y1 + (w / 1.1 - h) / 2
    # the view draws y down under the half-turn of ``world``: screen y = −y
    return [x0, x1], [-y1, -y0]


def scenario_points(config: SwarmConfig) -> list[tuple[float, float]]:
    """Points [m] a scenario's phases reach: the corners of each disperse region (grown by the
    chain's length and the staging offsets when a chain assembles there after it), each given
    goal, — splitting a chain the run starts with — where each module backs out to at most
    (its place in the chain times the clearance, straight back), and the path of a drive whose
    head is known (it stands where it started while the chain assembles)."""
    out: list[tuple[float, float]] = []
    head = config.start.chain[0] if config.start is not None else None
    region: tuple[tuple[float, float], tuple[float, float]] | None = None
    r = config.robot
    reach = ((len(config.modules) - 1) * (r.l1 + r.l2 + r.front_coupler + r.rear_coupler)
             + config.assembly.staging.back + config.assembly.staging.side)
    for phase in config.scenario or []:
        spec = phase.spec
        if isinstance(spec, AssemblePhase):
            head = spec.head if spec.head != "auto" else (
                spec.order[0] if spec.order != "auto" else None)
            if region is not None:  # a chain grows from somewhere in it, any way
                (cx, cy), (w, h) = region
                out += [(cx + sx * (w / 2 + reach), cy + sy * (h / 2 + reach))
                        for sx in (-1, 1) for sy in (-1, 1)]
        if isinstance(spec, DispersePhase) and spec.region is not None:
            region = (spec.region.centre, spec.region.area)
        elif isinstance(spec, DrivePhase) and spec.path is not None:
            out += [(float(x), float(y)) for x, y in spec.path]
        elif isinstance(spec, DrivePhase) and head is not None:
            out += drive_path(config.module(head).q0(), spec)
        if isinstance(spec, DispersePhase) and spec.region is not None:
            (cx, cy), (w, h) = spec.region.centre, spec.region.area
            out += [(cx + sx * w / 2, cy + sy * h / 2) for sx in (-1, 1) for sy in (-1, 1)]
        elif isinstance(spec, DispersePhase) and spec.poses is not None:
            out += [(p.x, p.y) for p in spec.poses]
        elif isinstance(spec, SplitPhase) and config.start is not None:
            for i, mid in enumerate(config.start.chain):
                m = config.module(mid)
                back = i * spec.clearance
                psi = math.radians(m.psi_deg)
                out.append((m.x - back * math.cos(psi), m.y - back * math.sin(psi)))
    return out


def drive_path(q_head: Sequence[float], spec: DrivePhase, ds: float = 0.05
               ) -> list[tuple[float, float]]:
    """The path [m] of the head's P on a drive from ``q_head`` [x, y, ψ, …]: its curvature
    integrated every ``ds`` metres."""
    x, y, psi = float(q_head[0]), float(q_head[1]), float(q_head[2])
    out = [(x, y)]
    for k in range(int(math.ceil((spec.length or 0.0) / ds))):
        psi += spec.curvature_at(k * ds) * ds
        x, y = x + ds * math.cos(psi), y + ds * math.sin(psi)
        out.append((x, y))
    return out


def grid_lines(x_range: Sequence[float], y_range: Sequence[float],
               spacing: float = GRID_SPACING) -> list[np.ndarray]:
    """Segments (2, 2) of a square grid, every ``spacing`` metres (times a power of ten: at most
    :data:`GRID_MAX_LINES` per axis), covering the ranges."""
    span = max(x_range[1] - x_range[0], y_range[1] - y_range[0])
    while span / spacing > GRID_MAX_LINES:
        spacing *= 10
    x0, x1 = math.floor(x_range[0] / spacing), math.ceil(x_range[1] / spacing)
    y0, y1 = math.floor(y_range[0] / spacing), math.ceil(y_range[1] / spacing)
    lines = [np.array([[i * spacing, y0 * spacing], [i * spacing, y1 * spacing]])
             for i in range(x0, x1 + 1)]
    lines += [np.array([[x0 * spacing, j * spacing], [x1 * spacing, j * spacing]])
              for j in range(y0, y1 + 1)]
    return lines


class Trail:
    """The path of one module's P, a point every ``spacing`` metres, in pieces of ``piece``
    points (each piece starts at the last point of the one before).

    The recorder draws the current piece again whenever it grows, and a full piece stays drawn
    under its own entity: a step costs at most ``piece`` points, whatever the length of the
    run (drawing the whole path every step made a 32-module run's recording 745 MB). The
    points are one float array (Rerun's fast path)."""

    def __init__(self, spacing: float = TRAIL_SPACING, piece: int = TRAIL_PIECE) -> None:
        if piece < 2:
            raise ValueError(f"a trail piece needs at least 2 points, not {piece}")
        self.spacing = spacing
        self.piece = piece
        self.index = 0
        """the number of the current piece (0 first)"""
        self.done: list[tuple[int, np.ndarray]] = []
        """full pieces (number, points) not taken yet (:meth:`take_done`)"""
        self._buf = np.empty((piece, 2))
        self._n = 0

    @property
    def points(self) -> np.ndarray:
        """The current piece, (n, 2), oldest first (a view: copy it to keep it)."""
        return self._buf[: self._n]

    def add(self, x: float, y: float) -> bool:
        """Add P = (x, y) if it moved far enough; True when the trail changed (a full piece is
        then put aside in :attr:`done` and the next begins at its last point)."""
        n = self._n
        if n:
            lx, ly = self._buf[n - 1]
            if math.hypot(x - lx, y - ly) < self.spacing:
                return False
        if n == self.piece:
            self.done.append((self.index, self._buf.copy()))
            self.index += 1
            self._buf[0] = self._buf[n - 1]
            n = 1
        self._buf[n] = x, y
        self._n = n + 1
        return True

    def take_done(self) -> list[tuple[int, np.ndarray]]:
        """The full pieces put aside since the last call."""
        out, self.done = self.done, []
        return out


# ---------------------------------------------------------------------------------------------
# the log
