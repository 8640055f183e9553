"""``artpark-swarm bench-docking``: Monte Carlo comparison of.

Random starts (e0 ~ U[0.5, 5] m, θ1, θ2 ~ U on the circle, φ0 ~ U[−30°, 30°]) from one seeded
Generator, the same starts for every controller; l1 = l2 = 0.1 m, the default limits, beacon
feedback (bearings → estimator), 60 s each at dt = 0.01 s. Success = the truth at the end
within 5 mm and 1° of the target with |φ| ≤ 5°. Runs hold still once docked, so they stop
there (the final state is the docked state; see :mod:`artpark_core.montecarlo`).

Estimators: ``paper`` uses the raw resection (its own §5 positioning, eqs 20–27 / ToTal);
every other controller the ``ekf`` estimator; ``--estimator`` forces one for all.
Work is spread over a "spawn" process pool (``--workers``, default 2).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import signal
import sys
import time
from typing import Any

import numpy as np

from artpark_protocol.errors import UserError
from artpark_protocol.runtime import write_json
from artpark_swarm import flags
from artpark_swarm.argtypes import check_run_length, starts_int

DEFAULT_N = 1000
DEFAULT_SEED = 2024


def configure(name: str, parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--controllers", default="paper,docking",
                        help="comma-separated controller names (paper is always included)")
    parser.add_argument("--n", type=starts_int, default=DEFAULT_N,
                        help="number of random starts (at most 100,000)")
    flags.add(parser, "seed", default=DEFAULT_SEED, help="seed of the starts")
    flags.add(parser, "noise_deg", default=0.0)
    flags.add(parser, "out", help="folder for PNGs, summary.json and failures.json")
    flags.add(parser, "json")
    flags.add(parser, "estimator", help="estimator for every controller (default: "
                                        "paper=resection, others=ekf)")
    flags.add(parser, "workers", default=2)
    flags.add(parser, "duration", default=60.0, help="simulated seconds per run")
    flags.add(parser, "dt", default=0.01)


def _controllers(text: str) -> list[str]:
    from artpark_core.controllers import CONTROLLERS

    names = [c.strip() for c in text.split(",") if c.strip()]
    if not names:
        raise UserError("--controllers: give at least one controller name")
    for c in names:
        try:
            CONTROLLERS.lookup(c)
        except ValueError as exc:
            raise UserError(f"--controllers: {exc}") from None
    if "paper" not in names:
        names.insert(0, "paper")
    return list(dict.fromkeys(names))


def validate(args: argparse.Namespace) -> dict[str, Any]:
    """Check the arguments; a one-line UserError naming the bad one."""
    check_run_length(args.duration, args.dt)
    if args.out is not None:
        try:
            args.out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"--out {args.out}: {exc.strerror}") from None
    controllers = _controllers(args.controllers)
    estimators = {c: args.estimator or ("resection" if c == "paper" else "ekf")
                  for c in controllers}
    return {"controllers": controllers, "estimators": estimators}


def _work(task: tuple) -> tuple[str, Any]:
    from artpark_core.montecarlo import run_start

    name, spec, index, start = task
    return name, run_start(spec, index, start)


def run_all(controllers: list[str], estimators: dict[str, str], starts: np.ndarray,
            sigma: float, seed: int, duration: float, dt: float, workers: int,
            progress: bool) -> dict[str, list]:
    """Every (controller, start) run, in a spawn pool; results per controller, by index."""
    from artpark_core.montecarlo import RunSpec

    specs = {c: RunSpec(controller=c, estimator=estimators[c], sigma=sigma, duration=duration,
                        dt=dt, seed=seed) for c in controllers}
    tasks = [(c, specs[c], i, tuple(float(v) for v in s))
             for c in controllers for i, s in enumerate(starts)]
    results: dict[str, list] = {c: [None] * len(starts) for c in controllers}
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    console = Console(stderr=True)
    with Progress("[progress.description]{task.description}", BarColumn(),
                  MofNCompleteColumn(), TimeElapsedColumn(), console=console,
                  disable=not progress, transient=False) as bar:
        bars = {c: bar.add_task(c, total=len(starts)) for c in controllers}
        if workers == 1:
            it = map(_work, tasks)
            for name, res in it:
                results[name][res.index] = res
                bar.advance(bars[name])
        else:
            previous = signal.signal(signal.SIGTERM, _terminate)
            try:
                # leaving the with-block (normally, or by SIGTERM/Ctrl-C) terminates the workers
                with mp.get_context("spawn").Pool(workers) as pool:
                    for name, res in pool.imap_unordered(_work, tasks, chunksize=4):
                        results[name][res.index] = res
                        bar.advance(bars[name])
            finally:
                signal.signal(signal.SIGTERM, previous)
    return results


def _terminate(signum: int, frame: object) -> None:
    """SIGTERM → KeyboardInterrupt, so that the pool's workers are stopped, not orphaned."""
    raise KeyboardInterrupt


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "—" if x is None else format(x, spec)


def print_table(summary: dict[str, dict], estimators: dict[str, str], default: str,
                to_stderr: bool, title: str) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    table = Table(title=title)
    for col in ("controller", "estimator", "success", "T/T0 median", "T/T0 p95",
                "final |φ| p95 [°]", "final pos median [mm]", "final pos p95 [mm]",
                "final head p95 [°]",
                "peak |φ| max [°]", "failures"):
        table.add_column(escape(col), justify="right" if col != "controller" else "left")
    for name, s in summary.items():
        label = f"{name} (default)" if name == default else name
        pos, pos50 = s["final_position_error_p95"], s["final_position_error_median"]
        table.add_row(label, estimators[name], f"{100 * s['success_rate']:.1f} %",
                      _fmt(s["time_ratio_median"]), _fmt(s["time_ratio_p95"]),
                      _fmt(s["final_phi_deg_p95"]), _fmt(None if pos50 is None else 1e3 * pos50),
                      _fmt(None if pos is None else 1e3 * pos),
                      _fmt(s["final_heading_error_deg_p95"]), _fmt(s["peak_phi_deg_max"], ".1f"),
                      str(len(s["failures"])))
    Console(stderr=to_stderr, width=max(150, Console(stderr=to_stderr).width)).print(table)


def run(args: argparse.Namespace) -> int:
    cfg = validate(args)
    from artpark_core.controllers import DEFAULT_CONTROLLER
    from artpark_core.montecarlo import random_starts, summarize

    controllers, estimators = cfg["controllers"], cfg["estimators"]
    default = DEFAULT_CONTROLLER if DEFAULT_CONTROLLER in controllers else controllers[-1]
    rng = np.random.default_rng(args.seed)
    starts = random_starts(args.n, rng)
    sigma = math.radians(args.noise_deg)
    t0 = time.perf_counter()
    results = run_all(controllers, estimators, starts, sigma, args.seed, args.duration,
                      args.dt, args.workers, progress=sys.stderr.isatty() or args.n >= 50)
    wall = time.perf_counter() - t0
    summary = {c: summarize(results[c]) for c in controllers}
    for c in controllers:
        summary[c]["estimator"] = estimators[c]
    failures = {c: [results[c][i].to_dict() for i in summary[c]["failures"]]
                for c in controllers}
    out: dict[str, Any] = {
        "default": default,
        "n": args.n, "seed": args.seed, "noise_deg": args.noise_deg,
        "duration": args.duration, "dt": args.dt, "wall_seconds": round(wall, 2),
        "controllers": summary,
        "failing_starts": {c: [f["start"] for f in failures[c]] for c in controllers},
    }
    title = (f"bench-docking: {args.n} starts, seed {args.seed}, bearing noise "
             f"{args.noise_deg}°, {wall:.0f} s")
    print_table(summary, estimators, default, to_stderr=args.json, title=title)
    if args.out is not None:
        from artpark_swarm.docking_figures import write_figures

        write_json(args.out / "summary.json", out)
        write_json(args.out / "failures.json", failures)
        paths = write_figures(args.out, starts, results, controllers, estimators, sigma,
                              args.seed, args.duration, args.dt)
        sys.stderr.write(f"wrote {len(paths) + 2} files to {args.out}\n")
    if args.json:
        sys.stdout.write(json.dumps(out) + "\n")
    return 0
