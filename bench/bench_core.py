"""Benchmark of artpark_core: resection throughput and accuracy, single-module closed-loop speed.

Run: ``python bench/bench_core.py [--n N] [--seed S]``. Prints one table from one run:

* ``resect`` vectorised over N poses (the baseline) and, on the same bearings, a plain numpy
  transcription of ToTal's published steps (position only: no reordering, no gating, no
  heading, no quality) — timed in alternation, best of 7 each (each after an untimed call of
  its own), so machine load hits both alike; the note of the ToTal row gives the rate of the
  full vectorised ``resect`` over it, and the page faults of one call of each. The C allocator
  is held first so that freed large arrays stay in the heap (:func:`hold_heap`): the plain
  ToTal makes about twenty temporaries of N doubles per call, and with glibc's default,
  self-adjusting thresholds whether they came back as recycled memory or as fresh pages that
  the kernel faults in on first touch depended on what else the program had allocated —
  measured at N = 10⁵: 38 ns a pose without page faults, 99 ns with 2312 a call, the same
  code on the same bearings, the difference one more array of 3N doubles alive beforehand
  (``resect``, whose work rows stay in cache, 58–66 ns either way). Held, the plain ToTal has
  its best case. Then the vector path called once per pose with
  (1, 3) rows in a Python loop; the single-pose fast path (plain floats, what a closed loop or a
  module process calls each step) called once per pose with (3,) rows; and
  ``scipy.optimize.least_squares`` on the same noise-free bearings (one solve per pose, started
  1 m behind the target with the heading implied by beacon B's bearing) — poses per second
  (µs per call in the note), speed relative to the vectorised baseline, median / max position
  error (noise-free), and median position error with σ = 1 mrad bearing noise (seeded).
* ``closed_loop.simulate``: controller ``paper``, ``RobotParams()`` defaults (limits on),
  60 s from (5, −π/4, π, 0), dt 0.01 — simulated seconds per wall second (best of 3 runs,
  truth and beacon runs alternating) for truth and for beacon feedback (noise-free), relative
  to truth feedback.

Poses are uniform in the approach region x ∈ [−3, 0] m, |y| ≤ 1.5 m, any heading, in the target
frame of the default layout (beacons A=(0.10, 0.05), B=(0.06, 0), C=(0.10, −0.05)).
"""

from __future__ import annotations

import argparse
import ctypes
import resource
import time
from collections.abc import Callable

import numpy as np
from rich.console import Console
from rich.table import Table
from scipy.optimize import least_squares

from artpark_core.angles import wrap
from artpark_core.closed_loop import simulate
from artpark_core.controllers import make_controller
from artpark_core.kinematics import beacons_in_target
from artpark_core.positioning import resect
from artpark_core.robot import RobotParams
from artpark_core.sensing import bearings

SIGMA = 1e-3
"""Bearing noise for the accuracy-under-noise column [rad]."""


def plain_total(br: np.ndarray, beacons: np.ndarray) -> np.ndarray:
    """ToTal (Pierlot & Van Droogenbroeck 2014) as published, in plain numpy: positions (N, 2).

    Beacons 1, 2, 3 are ``beacons`` in their given order, the bearings (N, 3) theirs; no cyclic
    reordering (so poses on the line through two beacons give inf/NaN), no gating, no heading.
    """
    (x1, y1), (x2, y2), (x3, y3) = beacons.tolist()
    x1, y1, x3, y3 = x1 - x2, y1 - y2, x3 - x2, y3 - y2  # relative to beacon 2
    t12 = 1.0 / np.tan(br[:, 1] - br[:, 0])  # cot(α2 − α1)
    t23 = 1.0 / np.tan(br[:, 2] - br[:, 1])  # cot(α3 − α2)
    t31 = (1.0 - t12 * t23) / (t12 + t23)
    x12, y12 = x1 + t12 * y1, y1 - t12 * x1  # modified circle centres
    x23, y23 = x3 - t23 * y3, y3 + t23 * x3
    x31, y31 = (x3 + x1) + t31 * (y3 - y1), (y3 + y1) - t31 * (x3 - x1)
    k31 = x1 * x3 + y1 * y3 + t31 * (x1 * y3 - x3 * y1)
    d = (x12 - x23) * (y23 - y31) - (y12 - y23) * (x23 - x31)
    return np.column_stack([x2 + k31 * (y12 - y23) / d, y2 + k31 * (x23 - x12) / d])


M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
"""glibc's ``mallopt`` parameters (malloc.h)."""


def hold_heap() -> bool:
    """Keep freed memory in the C heap for the rest of the process: glibc's trim threshold 1 GiB
    and mmap threshold 32 MiB (fixed, no longer adjusted to the sizes freed), so every large
    temporary after the first call of a function is recycled, already-mapped memory. False where
    that is not possible (no glibc ``mallopt``): the allocator is then left as it was."""
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(M_TRIM_THRESHOLD, 1 << 30)) and bool(mallopt(M_MMAP_THRESHOLD, 32 << 20))


def page_faults(fn: Callable[[], object]) -> int:
    """Minor page faults of the process during one call of ``fn``."""
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    fn()
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before


def best_times(fns: dict[str, Callable[[], object]], repeat: int) -> dict[str, float]:
    """Best wall time of each function [s] over ``repeat`` rounds; each round calls every
    function in turn, so a change in machine load hits them alike. Each timed call follows an
    untimed call of the same function, so its temporaries find the memory they would in a loop
    of its own calls, not what the other left behind (measured here with glibc's default
    thresholds: without the untimed call whichever ran second lost 10–40 %)."""
    best = dict.fromkeys(fns, float("inf"))
    for _ in range(repeat):
        for name, fn in fns.items():
            fn()
            t0 = time.perf_counter()
            fn()
            best[name] = min(best[name], time.perf_counter() - t0)
    return best


def best_time(fn: Callable[[], object], repeat: int) -> float:
    """Best wall time of ``repeat`` calls [s]."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def resect_loop(br: np.ndarray, beacons: np.ndarray) -> np.ndarray:
    """The vector path, one (1, 3) row per call."""
    out = np.empty_like(br)
    for i in range(len(br)):
        out[i] = resect(br[i : i + 1], beacons)[0][0]
    return out


def resect_single(br: np.ndarray, beacons: np.ndarray) -> np.ndarray:
    """The single-pose fast path, one (3,) row per call."""
    out = np.empty_like(br)
    for i in range(len(br)):
        out[i] = resect(br[i], beacons)[0]
    return out


def resect_lsq(br: np.ndarray, beacons: np.ndarray) -> np.ndarray:
    """Nonlinear least squares on the bearing residuals, one solve per pose."""
    out = np.empty_like(br)
    xy0 = np.array([-1.0, 0.0])
    to_b = beacons[1] - xy0
    for i in range(len(br)):
        measured = br[i]

        def residual(p: np.ndarray, measured: np.ndarray = measured) -> np.ndarray:
            d = beacons - p[:2]
            return np.asarray(wrap(np.arctan2(d[:, 1], d[:, 0]) - p[2] - measured))

        psi0 = float(np.arctan2(to_b[1], to_b[0]) - measured[1])
        sol = least_squares(residual, np.array([xy0[0], xy0[1], psi0]), xtol=1e-15, ftol=1e-15,
                            gtol=1e-15)
        out[i] = sol.x[0], sol.x[1], wrap(sol.x[2])
    return out


def position_errors(est: np.ndarray, truth: np.ndarray) -> tuple[float, float, int]:
    """(median, max) position error over finite estimates [m], and the count of NaN ones."""
    err = np.hypot(*(est[:, :2] - truth[:, :2]).T)
    finite = np.isfinite(err)
    return float(np.median(err[finite])), float(np.max(err[finite])), int((~finite).sum())


def sim_rates(feedbacks: tuple[str, ...], repeat: int = 3) -> dict[str, tuple[float, float]]:
    """Per feedback: (simulated seconds per wall second, best of ``repeat`` runs; final e) of a
    60 s run. The feedbacks' runs alternate, so a change in machine load hits them alike."""
    params = RobotParams()
    start = np.array([5.0, -np.pi / 4, np.pi, 0.0])
    best = dict.fromkeys(feedbacks, float("inf"))
    e_end = dict.fromkeys(feedbacks, float("nan"))
    for _ in range(repeat):
        for feedback in feedbacks:
            ctrl = make_controller("paper", params)
            t0 = time.perf_counter()
            traj = simulate(params, ctrl, start, duration=60.0, dt=0.01, feedback=feedback)
            best[feedback] = min(best[feedback], time.perf_counter() - t0)
            e_end[feedback] = float(traj.e[-1])
    return {f: (60.0 / best[f], e_end[f]) for f in feedbacks}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000, help="poses for the vectorised resect")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    rng = np.random.default_rng(args.seed)
    beacons = beacons_in_target(RobotParams(), RobotParams())
    n = args.n
    poses = np.column_stack([rng.uniform(-3.0, 0.0, n), rng.uniform(-1.5, 1.5, n),
                             rng.uniform(-np.pi, np.pi, n)])
    br = bearings(poses, beacons)

    noisy = bearings(poses, beacons, SIGMA, np.random.default_rng(args.seed + 1))
    n_loop, n_lsq = min(n, 5_000), min(n, 1_000)

    Row = tuple[str, int, float, str, float, tuple[float, float, int], float, str]
    rows: list[Row] = []
    held = hold_heap()
    fns: dict[str, Callable[[], object]] = {"resect": lambda: resect(br, beacons),
                                            "plain": lambda: plain_total(br, beacons)}
    times = best_times(fns, 7)
    faults = {name: page_faults(fn) for name, fn in fns.items()}
    rate_vec, rate_plain = n / times["resect"], n / times["plain"]
    rows.append(("resect, vectorised (ToTal)", n, rate_vec, "poses/s", 1.0,
                 position_errors(resect(br, beacons)[0], poses),
                 position_errors(resect(noisy, beacons)[0], poses)[0],
                 f"{1e6 / rate_vec:.3f} µs/pose; {faults['resect']} page faults a call"))
    with np.errstate(divide="ignore", invalid="ignore"):
        plain_err = position_errors(plain_total(br, beacons), poses)
        plain_noisy = position_errors(plain_total(noisy, beacons), poses)[0]
    rows.append(("plain numpy ToTal (position only)", n, rate_plain, "poses/s",
                 rate_plain / rate_vec, plain_err, plain_noisy,
                 f"{1e6 / rate_plain:.3f} µs/pose; {faults['plain']} page faults a call; "
                 f"resect ÷ this: {rate_vec / rate_plain:.2f}"))

    per_pose: list[tuple[str, Callable[[np.ndarray, np.ndarray], np.ndarray], int]] = [
        ("resect, vector path per pose ((1, 3) rows)", resect_loop, n_loop),
        ("resect, single-pose fast path (per call)", resect_single, n_loop),
        ("scipy least_squares, per pose", resect_lsq, n_lsq),
    ]
    for name, solve, count in per_pose:
        rate = count / best_time(lambda solve=solve, count=count: solve(br[:count], beacons),
                                 3 if solve is resect_single else 1)
        rows.append((name, count, rate, "poses/s", rate / rate_vec,
                     position_errors(solve(br[:count], beacons), poses[:count]),
                     position_errors(solve(noisy[:count], beacons), poses[:count])[0],
                     f"{1e6 / rate:.1f} µs/call"))

    sims = sim_rates(("truth", "beacons"))
    (sim_truth, e_truth), (sim_beacon, e_beacon) = sims["truth"], sims["beacons"]

    table = Table(title="artpark_core benchmark (one run)")
    cols = ("case", "N", "rate", "unit", "× baseline", "median err \\[m]", "max err \\[m]", "NaN",
            f"median err, σ={SIGMA * 1e3:g} mrad \\[m]", "note")
    for col in cols:
        table.add_column(col, justify="left" if col in ("case", "unit", "note") else "right",
                         no_wrap=col == "case")
    for name, count, rate, unit, ratio, (med, mx, nan), noisy_med, note in rows:
        table.add_row(name, f"{count:,}", f"{rate:,.0f}", unit, f"{ratio:.3g}", f"{med:.2e}",
                      f"{mx:.2e}", str(nan), f"{noisy_med:.2e}", note)
    table.add_section()
    table.add_row("closed loop, truth feedback", "60 s", f"{sim_truth:,.1f}", "sim s / wall s",
                  "1", "", "", "", "", f"e(60 s) = {e_truth:.4f} m")
    table.add_row("closed loop, beacon feedback", "60 s", f"{sim_beacon:,.1f}", "sim s / wall s",
                  f"{sim_beacon / sim_truth:.3g}", "", "", "", "", f"e(60 s) = {e_beacon:.4f} m")
    console = Console(width=200)
    console.print(table)
    console.print("baseline: resect rows vs the vectorised resect; closed-loop rows vs truth "
                  "feedback (controller 'paper', RobotParams() defaults, start (5, −π/4, π, 0), "
                  "dt 0.01, best of 3). Errors: noise-free bearings unless stated.")
    console.print("large arrays freed stay in the heap (glibc mallopt: trim threshold 1 GiB, "
                  "mmap threshold 32 MiB)" if held else
                  "the C allocator runs with its default thresholds (no glibc mallopt here)")
    console.print(f"vectorised resect (pose, heading, quality, gates) ÷ plain numpy ToTal "
                  f"(position only), same bearings, best of 7 alternating, each after a "
                  f"warm-up call: "
                  f"{rate_vec / rate_plain:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
