"""``artpark-swarm bench-assembly``: how fast swarms assemble, per size and strategy.

For every size N and trial k a random scatter is drawn — its seed from ``--seed``, N and k
alone (:func:`scatter_seeds`), so the same scatters for every strategy, and a size's scatters
do not change when other sizes are added — over an area of the density of
``configs/16mod.yaml`` (9 x 8 m for 16 modules, sides scaled by sqrt(N / 16)), 1 m between P
points. Each (scatter, strategy) is one real swarm run: ``artpark-swarm up CONFIG --json`` as a
child process (the very code path of ``up``: coordinator, recorder, one process per module,
lockstep, no viewer), the strategy set through the config's ``assembly.strategy``, its
``summary.json`` read afterwards. The run folders live in a temporary folder and are deleted
after each run (a recording takes ~1 kB per module-step); with ``--out`` each run's summary is
kept as ``DIR/runs/N<N>-<k>-<strategy>.json``.

Per size and strategy: assembled rate, clean rate (the summary's ``clean``), collisions (the
total over the trials), the assembly's simulated time (median and p95 over the assembled
runs), the wall time of the whole ``up`` (median), the real-time factor (sim time / wall time,
median) and, per size, the speed-up of parallel over sequential: the median over the scatters
both assembled of sequential sim time / parallel sim time. Where the time goes (medians, from
each summary's ``cpu``): the stepping's real-time factor (sim time / the coordinator's wall time
from the first step to the last: start-up and shut-down left out), the CPU every process used
per step while stepping [ms] — of the modules, the coordinator, the recorder and the
launcher — and the CPU all of them used to start up [s].
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, get_args

import numpy as np

from artpark_protocol.config import MAX_MODULES, AssemblySettings
from artpark_protocol.errors import UserError
from artpark_protocol.runtime import write_json
from artpark_swarm import flags
from artpark_swarm.argtypes import positive_int
from artpark_swarm.summary import CPU_ROLES
from artpark_swarm.supervisor import stop_up

STRATEGIES: tuple[str, ...] = get_args(AssemblySettings.model_fields["strategy"].annotation)
"""The config's ``assembly.strategy`` values."""
DEFAULT_SIZES = "4,8,16,32"
DEFAULT_SEED = 2024
MAX_TRIALS = 1000
"""Trials per size (each is a whole swarm run per strategy)."""
REFERENCE = (16, 9.0, 8.0)
"""The density of every scatter: N modules in W x H m (configs/16mod.yaml)."""
MIN_SEPARATION = 1.0
"""[m] between P points, as in configs/16mod.yaml."""
SECONDS_PER_MODULE = 100.0
"""sim.duration per module: a run that has not assembled by then counts as not assembled."""
STOP_GRACE = 60.0
"""Wall seconds a child ``up`` gets to stop its swarm after SIGTERM before it is killed."""


def configure(name: str, parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sizes", default=DEFAULT_SIZES, metavar="N,N,...",
                        help=f"swarm sizes, 2 to {MAX_MODULES} (default {DEFAULT_SIZES})")
    parser.add_argument("--trials", type=positive_int, default=3, metavar="K",
                        help=f"scatters per size, at most {MAX_TRIALS} (default 3)")
    flags.add(parser, "seed", default=DEFAULT_SEED, help="seed of the scatters")
    parser.add_argument("--strategies", default=",".join(STRATEGIES), metavar="S,S",
                        help=f"assembly strategies, of {', '.join(STRATEGIES)} "
                             f"(default {','.join(STRATEGIES)})")
    flags.add(parser, "out", help="folder for table.txt, summary.json and assembly_time.png")
    flags.add(parser, "json")


def parse_sizes(text: str) -> list[int]:
    """``--sizes``: distinct integers 2 to MAX_MODULES, in the order given."""
    sizes: list[int] = []
    for part in text.split(","):
        part = part.strip()
        try:
            n = int(part)
        except ValueError:
            raise UserError(f"--sizes: not an integer: {part!r}") from None
        if not 2 <= n <= MAX_MODULES:
            raise UserError(f"--sizes: {n}: a swarm has 2 to {MAX_MODULES} modules")
        if n in sizes:
            raise UserError(f"--sizes: {n} listed twice")
        sizes.append(n)
    return sizes


def parse_strategies(text: str) -> list[str]:
    """``--strategies``: distinct names of :data:`STRATEGIES`."""
    names: list[str] = []
    for part in text.split(","):
        part = part.strip()
        if part not in STRATEGIES:
            raise UserError(f"--strategies: unknown strategy {part!r} (one of "
                            f"{', '.join(STRATEGIES)})")
        if part in names:
            raise UserError(f"--strategies: {part} listed twice")
        names.append(part)
    return names


def validate(args: argparse.Namespace) -> tuple[list[int], list[str]]:
    """The sizes and strategies; a one-line UserError naming the bad argument."""
    sizes = parse_sizes(args.sizes)
    strategies = parse_strategies(args.strategies)
    if args.trials > MAX_TRIALS:
        raise UserError(f"--trials: at most {MAX_TRIALS}, got {args.trials}")
    if args.out is not None:
        try:
            args.out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"--out {args.out}: {exc.strerror or exc}") from None
    return sizes, strategies


def area_for(n: int) -> tuple[float, float]:
    """The scatter's area for ``n`` modules: :data:`REFERENCE`'s density."""
    n0, w0, h0 = REFERENCE
    s = math.sqrt(n / n0)
    return round(w0 * s, 2), round(h0 * s, 2)


def scatter_seeds(seed: int, n: int, trials: int) -> list[int]:
    """The scatter seeds of size ``n``: from (seed, n) alone."""
    rng = np.random.default_rng([seed, n])
    return [int(s) for s in rng.integers(0, 2**31 - 1, size=trials)]


def free_port() -> int:
    """A free TCP port on loopback (``up`` claims it for the run; one that was taken in between
    makes that run exit 2, reported)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def trial_config(n: int, k: int, scatter_seed: int, strategy: str) -> dict[str, Any]:
    """The config of one run: the scatter, the strategy, a port of its own."""
    w, h = area_for(n)
    return {
        "swarm": f"bench-n{n}-t{k}-{strategy}-{os.getpid()}",
        "zenoh": {"listen": [f"tcp/127.0.0.1:{free_port()}"]},
        "sim": {"dt": 0.01, "control_period": 0.05, "duration": SECONDS_PER_MODULE * n,
                "seed": scatter_seed, "join_timeout": 60.0 + 5.0 * n,
                "step_timeout": 30.0},
        "controller": {"name": "docking"},
        "perception": {"feedback": "beacons", "sigma_deg": 0.1},
        "modules": {"scatter": {"n": n, "area": [w, h], "min_separation": MIN_SEPARATION,
                                "seed": scatter_seed}},
        "assembly": {"head": "auto", "order": "auto", "strategy": strategy},
    }


@dataclass
class Trial:
    """One run's outcome, from its summary.json."""

    n: int
    k: int
    strategy: str
    scatter_seed: int
    assembled: bool
    clean: bool
    collisions: int
    sim_time: float
    wall_time: float
    exit_code: int
    stepping_wall: float | None = None
    """[s] the coordinator's wall time from the first step to the last"""
    cpu_ms_per_step: dict[str, float] | None = None
    """[ms] CPU per step while stepping, by role (modules, coordinator, recorder, launcher)"""
    start_up_cpu: float | None = None
    """[s] the CPU all processes used to start up"""

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def run_trial(n: int, k: int, scatter_seed: int, strategy: str, tmp: Path,
              on_line: Any = None) -> Trial:
    """One swarm run through ``artpark-swarm up`` as a child; its Trial. ``on_line(text)`` is
    called with each line the child prints on stderr (its coordinator events)."""
    import yaml

    folder = Path(tempfile.mkdtemp(prefix=f"n{n}-{k}-{strategy}-", dir=tmp))
    cfg = folder / "config.yaml"
    cfg.write_text(yaml.safe_dump(trial_config(n, k, scatter_seed, strategy)))
    run_dir = folder / "run"
    err_path = folder / "up.err"
    with open(err_path, "wb") as err, open(os.devnull, "wb") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "artpark_swarm.cli", "up", str(cfg), "--out", str(run_dir),
             "--json"], stdin=subprocess.DEVNULL, stdout=out, stderr=err,
            start_new_session=True)  # Ctrl-C reaches it through us, once
    try:
        with open(err_path, "rb") as follow:
            while proc.poll() is None:
                _relay(follow, on_line)
                time.sleep(0.2)
            _relay(follow, on_line)
    finally:
        stop_up(proc, STOP_GRACE)
    code = proc.returncode
    summary_path = run_dir / "summary.json"
    if code == 2 or not summary_path.exists():
        last = err_path.read_text(errors="replace").strip().splitlines()
        raise UserError(f"a run of {n} modules ({strategy}, scatter seed {scatter_seed}) "
                        f"failed with exit code {code}: {last[-1] if last else 'no output'}")
    s = json.loads(summary_path.read_text())
    cpu = s.get("cpu") or {}
    steps = int(s["steps"])
    trial = Trial(n=n, k=k, strategy=strategy, scatter_seed=scatter_seed,
                  assembled=bool(s["assembled"]), clean=bool(s["clean"]),
                  collisions=len(s["collisions"]), sim_time=float(s["sim_time"]),
                  wall_time=float(s["wall_time"]), exit_code=code,
                  stepping_wall=cpu.get("stepping_wall"),
                  cpu_ms_per_step={role: 1000 * sec / steps
                                   for role, sec in cpu["stepping"].items()}
                  if cpu and steps else None,
                  start_up_cpu=cpu.get("start_up_total"))
    _remove(folder)
    return trial


def _relay(follow: Any, on_line: Any) -> None:
    for raw in follow.read().decode(errors="replace").splitlines():
        if on_line is not None and raw.strip():
            on_line(raw.strip())


def _remove(folder: Path) -> None:
    import shutil

    shutil.rmtree(folder, ignore_errors=True)


def _median(xs: list[float]) -> float | None:
    return float(np.median(xs)) if xs else None


def _p95(xs: list[float]) -> float | None:
    return float(np.percentile(xs, 95)) if xs else None


def summarize(trials: list[Trial], sizes: list[int], strategies: list[str]
              ) -> dict[str, Any]:
    """The ``--json`` object: ``{"sizes": {N: {STRATEGY: {...}}}, "speedup": {N: median}}``."""
    out: dict[str, Any] = {"sizes": {}, "speedup": {}}
    for n in sizes:
        per: dict[str, Any] = {}
        for st in strategies:
            ts = [t for t in trials if t.n == n and t.strategy == st]
            done = [t.sim_time for t in ts if t.assembled]
            per[st] = {
                "trials": len(ts),
                "assembled_rate": sum(t.assembled for t in ts) / len(ts) if ts else None,
                "clean_rate": sum(t.clean for t in ts) / len(ts) if ts else None,
                "collisions": sum(t.collisions for t in ts),
                "sim_time_median": _median(done),
                "sim_time_p95": _p95(done),
                "wall_time_median": _median([t.wall_time for t in ts]),
                "realtime_factor_median": _median([t.sim_time / t.wall_time for t in ts
                                                   if t.wall_time > 0]),
            }
        out["sizes"][str(n)] = per
        ratios = []
        by = {(t.strategy, t.k): t for t in trials if t.n == n and t.strategy in strategies}
        for (st, k), t in by.items():
            if st != "parallel":
                continue
            seq = by.get(("sequential", k))
            if seq is not None and seq.assembled and t.assembled and t.sim_time > 0:
                ratios.append(seq.sim_time / t.sim_time)
        out["speedup"][str(n)] = _median(ratios)
    return out


def where_the_time_goes(trials: list[Trial], sizes: list[int], strategies: list[str]
                        ) -> dict[str, Any]:
    """Per size and strategy (medians over the trials): the stepping's real-time factor
    (``stepping_realtime_factor``), the CPU per step while stepping by role and of all of them
    [ms] (``cpu_ms_per_step``) and the CPU of the start-up [s] (``start_up_cpu``)."""
    out: dict[str, Any] = {}
    for n in sizes:
        out[str(n)] = {}
        for st in strategies:
            ts = [t for t in trials if t.n == n and t.strategy == st]
            out[str(n)][st] = {
                "stepping_realtime_factor": _median(
                    [t.sim_time / t.stepping_wall for t in ts if t.stepping_wall]),
                "cpu_ms_per_step": {
                    role: _median([t.cpu_ms_per_step[role] for t in ts if t.cpu_ms_per_step])
                    for role in CPU_ROLES} | {"all": _median(
                        [sum(t.cpu_ms_per_step.values()) for t in ts if t.cpu_ms_per_step])},
                "start_up_cpu": _median([t.start_up_cpu for t in ts
                                         if t.start_up_cpu is not None]),
            }
    return out


def _fmt(x: float | None, spec: str = ".1f", suffix: str = "") -> str:
    return "—" if x is None else format(x, spec) + suffix


def _rate(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.0f} %"


def table(result: dict[str, Any], title: str) -> Any:
    from rich.markup import escape
    from rich.table import Table

    t = Table(title=title)
    for col in ("modules", "strategy", "trials", "assembled", "clean", "collisions",
                "sim time median [s]", "sim time p95 [s]", "wall median [s]", "RTF median",
                "speed-up"):
        t.add_column(escape(col), justify="left" if col == "strategy" else "right")
    for n, per in result["sizes"].items():
        for i, (st, r) in enumerate(per.items()):
            t.add_row(n if i == 0 else "", st, str(r["trials"]), _rate(r["assembled_rate"]),
                      _rate(r["clean_rate"]), str(r["collisions"]), _fmt(r["sim_time_median"]),
                      _fmt(r["sim_time_p95"]), _fmt(r["wall_time_median"]),
                      _fmt(r["realtime_factor_median"], ".2f"),
                      _fmt(result["speedup"][n], ".2f", " x") if i == 0 else "")
    return t


def cpu_table(where: dict[str, Any], title: str) -> Any:
    """:func:`where_the_time_goes` as a table."""
    from rich.markup import escape
    from rich.table import Table

    t = Table(title=title)
    for col in ("modules", "strategy", "stepping RTF", *(f"{r} [ms/step]" for r in CPU_ROLES),
                "all [ms/step]", "start-up CPU [s]"):
        t.add_column(escape(col), justify="left" if col == "strategy" else "right")
    for n, per in where.items():
        for i, (st, r) in enumerate(per.items()):
            ms = r["cpu_ms_per_step"]
            t.add_row(n if i == 0 else "", st, _fmt(r["stepping_realtime_factor"], ".2f"),
                      *(_fmt(ms.get(role), ".2f") for role in (*CPU_ROLES, "all")),
                      _fmt(r["start_up_cpu"]))
    return t


def plot(result: dict[str, Any], trials: list[Trial], path: Path) -> None:
    """Assembly sim time against size, per strategy: every assembled run, the median joined."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    sizes = [int(n) for n in result["sizes"]]
    strategies = list(next(iter(result["sizes"].values())))
    for i, st in enumerate(strategies):
        colour = f"C{i}"
        pts = [(t.n, t.sim_time) for t in trials if t.strategy == st and t.assembled]
        if pts:
            xs, ys = zip(*pts, strict=True)
            ax.scatter(xs, ys, s=14, alpha=0.4, color=colour)
        med = [(n, result["sizes"][str(n)][st]["sim_time_median"]) for n in sizes]
        med = [(n, m) for n, m in med if m is not None]
        if med:
            xs, ys = zip(*med, strict=True)
            ax.plot(xs, ys, "o-", color=colour, label=f"{st} (median)")
        else:
            ax.plot([], [], "o-", color=colour, label=f"{st} (none assembled)")
    ax.set_xlabel("modules")
    ax.set_ylabel("assembly time (simulated) [s]")
    ax.set_xticks(sizes)
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax.set_title("bench-assembly: time to assemble one chain")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    sizes, strategies = validate(args)
    from rich.console import Console
    from rich.markup import escape
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    err = Console(stderr=True)
    plan = [(n, k, seed, st) for n in sizes
            for k, seed in enumerate(scatter_seeds(args.seed, n, args.trials))
            for st in strategies]
    trials: list[Trial] = []
    t0 = time.monotonic()
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        with tempfile.TemporaryDirectory(prefix="bench-assembly-") as tmp, Progress(
                TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                TimeElapsedColumn(), TextColumn("{task.fields[last]}"), console=err,
                transient=False) as bar:
            task = bar.add_task("runs", total=len(plan), last="")
            for n, k, seed, st in plan:
                bar.update(task, description=f"N={n} {st} trial {k + 1}/{args.trials}",
                           last="starting")
                trial = run_trial(n, k, seed, st, Path(tmp), on_line=lambda line: bar.update(
                    task, last=escape(line[:70])))
                trials.append(trial)
                if args.out is not None:
                    (args.out / "runs").mkdir(exist_ok=True)
                    write_json(args.out / "runs" / f"N{n}-{k}-{st}.json", trial.to_dict())
                bar.advance(task)
    finally:
        signal.signal(signal.SIGTERM, previous)
    wall = time.monotonic() - t0
    result = summarize(trials, sizes, strategies)
    title = (f"bench-assembly: sizes {','.join(map(str, sizes))}, {args.trials} trial(s), "
             f"seed {args.seed}, {wall:.0f} s")
    tab = table(result, title)
    spent = where_the_time_goes(trials, sizes, strategies)
    where = cpu_table(spent, "where the time goes (medians; CPU of every process, user + "
                             "system, all threads)")
    Console(stderr=args.json, width=max(140, err.width)).print(tab)
    Console(stderr=args.json, width=max(140, err.width)).print(where)
    if args.out is not None:
        with open(args.out / "table.txt", "w") as f:
            Console(file=f, width=160, no_color=True).print(tab)
            Console(file=f, width=160, no_color=True).print(where)
        write_json(args.out / "summary.json", {
            **result, "seed": args.seed, "trials": args.trials, "strategies": strategies,
            "areas": {str(n): list(area_for(n)) for n in sizes},
            "min_separation": MIN_SEPARATION, "wall_seconds": round(wall, 1),
            "where_the_time_goes": spent,
            "runs": [t.to_dict() for t in trials]})
        plot(result, trials, args.out / "assembly_time.png")
        err.print(f"wrote table.txt, summary.json, assembly_time.png to {args.out}", markup=False)
    if args.json:
        sys.stdout.write(json.dumps(result) + "\n")
    return 0


def _terminate(signum: int, frame: object) -> None:
    """SIGTERM → KeyboardInterrupt: the running child is stopped (:func:`_stop`), not orphaned."""
    raise KeyboardInterrupt
