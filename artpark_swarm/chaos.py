"""``artpark-swarm chaos``: kill processes of real swarm runs and measure how the swarm copes.

Each trial is one ``artpark-swarm up CONFIG --json`` child process (the very code path of
``up``) with its own run folder ``DIR/trial-NN`` and its own copy of the config
(``trial-NN/chaos-config.json``: the effective config, ``supervision.restart`` set from
``--restart``, default the config's own). While it runs, the bench watches the swarm's bus
and, at sim times drawn for the trial, SIGKILLs one process of the chosen kinds (``module``,
``coordinator``, ``recorder``) — only that pid, and only after checking from
``/proc/<pid>/cmdline`` that it is a process of this trial's run folder. ``--hang`` sends
SIGSTOP instead: the process hangs with its connections and its liveliness token open, as a
deadlocked one does. A module: the coordinator finds it silent after ``sim.step_timeout``
(``stalled``). The recorder: the clock holds once it is ``supervision.recorder_lag`` steps
behind, and it is stalled when it takes no Tick for ``sim.step_timeout`` then. The
coordinator: its hub stops answering, and zenoh's lease (10 s) ends every session to it. Each
way the launcher kills it, and with ``--restart on-failure`` starts it again.

**Sim time** comes from the bus: a second zenoh session with the launcher's credentials
(``trial-NN/secrets/launcher.cred``; the hub's ACL lets the launcher subscribe to the whole
swarm) subscribes to the clock (the latest Tick) and the coordinator's events. It is passive:
it publishes nothing and declares no liveliness token (the coordinator counts tokens as
members). After the coordinator has been killed the session is opened afresh every
:data:`WATCH_RETRY` seconds (a resumed coordinator is a new hub). When no session can be opened
within :data:`WATCH_GIVE_UP` seconds the sim time is estimated from the wall time since
``run.json`` appeared and the reference run's real-time factor (``sim_time_source:
"estimate"``).

**Kill times** (:func:`draw_kills`): for trial k, a numpy Generator seeded with ``[seed, k]``
draws ``--kills-per-trial`` sim times uniformly in ``--window`` (sorted), the kind of each
(uniform among the ``--kill`` kinds) and a number in [0, 1) that picks the instance among the
live processes of that kind (sorted by name) at the moment of the kill. ``--window LO,HI`` is a
fraction of the sim time of an undisturbed run (default 0.1,0.6): that run is trial 0, the
*reference*, run first with the same config; ``--window 2s,8s`` is in sim seconds (no
reference run). The draws depend on the seed and the trial number alone, not on ``--trials``.

**Per trial** (and in total): the outcome — ``full`` (every configured module in the summary's
``chain``), ``reduced`` (``assembled``, but not every module in the chain: the ``lost`` ones),
or ``not assembled``; the
lost modules (the summary's ``lost``; ``null`` when the summary has no such field); restarts
(``run.json`` process instances beyond the first per name); per kill the time to recovery
(the first ``replan``/``rejoined``/``resumed`` coordinator event after the kill, else the start
of the replacement instance in ``run.json``; ``recovery_via`` says which); the recordings
verified (every ``recording*.rrd`` of the trial folder passes ``rerun rrd verify``); the steps
missing from the recordings (steps 0 .. summary.steps − 1 on no file's ``step`` timeline); and
the processes left running after ``up`` exited (every pid of ``run.json`` must be gone; one
that is not is killed and counted). The steps a recording should hold are the summary's
``steps`` when the coordinator reported a result, else the last Tick seen on the bus + 1
(``steps_basis``: ``summary`` | ``bus``; the trial's ``sim_time`` likewise). A field the run
does not provide is ``null`` (``n/a`` in the table).

``DIR`` (default ``runs/chaos-<swarm>-<time>``) gets ``chaos.json`` (the ``--json`` report),
``table.txt`` and per trial ``trial-NN/``: ``up``'s run folder plus ``chaos-config.json`` (its
input), ``up.out``/``up.err`` and ``chaos.json`` (the trial's report). A folder that already
holds a ``trial-*`` is refused.

Exit code 0 when every trial (not the reference) assembled, full or reduced; 1 otherwise; 2 for
bad arguments or a trial whose ``up`` said its input was bad.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_args

import numpy as np

from artpark_protocol.config import SupervisionSettings, SwarmConfig
from artpark_protocol.errors import UserError
from artpark_protocol.runtime import write_json
from artpark_swarm import flags
from artpark_swarm.argtypes import positive, positive_int
from artpark_swarm.recordings import missing_ranges, recorded_steps, recording_files
from artpark_swarm.supervisor import stop_up

KINDS: tuple[str, ...] = ("module", "coordinator", "recorder")
"""What ``--kill`` may name: the roles of ``run.json``'s processes."""
DEFAULT_KINDS = "module"
DEFAULT_WINDOW = "0.1,0.6"
DEFAULT_SEED = 2024
DEFAULT_TRIALS = 3
MAX_TRIALS = 1000
MAX_KILLS = 100
"""Kills per trial."""
DEFAULT_TRIAL_TIMEOUT = 900.0
"""Wall seconds one trial's ``up`` may take before it is stopped (counted as timed out)."""
RECOVERY_EVENTS: tuple[str, ...] = ("replan", "rejoined", "resumed")
"""Coordinator events that say the swarm has taken a loss in."""
STOP_GRACE = 60.0
"""Wall seconds a child ``up`` gets to stop its swarm after SIGTERM before it is killed."""
WATCH_RETRY = 0.5
"""Wall seconds between attempts to open the bus session (also its connect timeout)."""
WATCH_GIVE_UP = 10.0
"""Wall seconds after ``run.json`` appeared without a bus session: estimate sim time instead."""
POLL = 0.005
"""Wall seconds between polls while nothing arrives (lockstep runs ~100 steps a wall second)."""
LEFTOVER_WAIT = 5.0
"""Wall seconds a left-over process gets to vanish after its SIGKILL."""
VERIFY_TIMEOUT = 120.0
"""Wall seconds of one ``rerun rrd verify``."""


RESTART_CHOICES: tuple[str, ...] = get_args(SupervisionSettings.model_fields["restart"].annotation)
"""``--restart`` values (the config's ``supervision.restart``)."""


def configure(name: str, parser: argparse.ArgumentParser) -> None:
    flags.add(parser, "config")
    parser.add_argument("--trials", type=positive_int, default=DEFAULT_TRIALS, metavar="K",
                        help=f"trials, one after another, at most {MAX_TRIALS} "
                             f"(default {DEFAULT_TRIALS})")
    flags.add(parser, "seed", default=DEFAULT_SEED, help="seed of the kill draws")
    parser.add_argument("--kill", default=DEFAULT_KINDS, metavar="KIND,KIND",
                        help=f"kinds of process to kill, of {', '.join(KINDS)} "
                             f"(default {DEFAULT_KINDS})")
    parser.add_argument("--kills-per-trial", type=positive_int, default=1, metavar="N",
                        dest="kills_per_trial",
                        help=f"kills (SIGKILL, or SIGSTOP with --hang) per trial, at most "
                             f"{MAX_KILLS} (default 1)")
    parser.add_argument("--hang", action="store_true",
                        help="SIGSTOP instead of SIGKILL: the process hangs with its "
                             "connections open, as a deadlocked one does")
    parser.add_argument("--restart", choices=RESTART_CHOICES, default=None,
                        help="the trials' supervision.restart (default: the config's)")
    parser.add_argument("--window", default=DEFAULT_WINDOW, metavar="LO,HI",
                        help="when to kill: fractions of an undisturbed run's sim time "
                             "(measured in a reference trial 0), or sim seconds as 2s,8s "
                             f"(default {DEFAULT_WINDOW})")
    parser.add_argument("--trial-timeout", type=positive, default=DEFAULT_TRIAL_TIMEOUT,
                        metavar="S", dest="trial_timeout",
                        help="wall seconds one trial may take before it is stopped "
                             f"(default {DEFAULT_TRIAL_TIMEOUT:g})")
    flags.add(parser, "out", help="folder of the trials (default: runs/chaos-<swarm>-<time>)")
    flags.add(parser, "json", help="print the report as one JSON object on stdout")


# -- arguments --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Window:
    """When to kill: ``lo``..``hi`` as fractions of the reference run's sim time, or in sim
    seconds (``seconds``)."""

    lo: float
    hi: float
    seconds: bool

    def sim_range(self, reference: float | None) -> tuple[float, float]:
        """The window in sim seconds (``reference``: the undisturbed run's sim time)."""
        if self.seconds:
            return self.lo, self.hi
        if reference is None:
            raise ValueError("a window in fractions needs the reference sim time")
        return self.lo * reference, self.hi * reference

    def to_dict(self) -> dict[str, Any]:
        return {"lo": self.lo, "hi": self.hi,
                "unit": "sim_seconds" if self.seconds else "fraction"}


_NUMBER = re.compile(r"^[0-9]+(\.[0-9]*)?([eE][-+]?[0-9]+)?$|^\.[0-9]+$")


def parse_window(text: str) -> Window:
    """``--window``: ``LO,HI`` fractions with 0 ≤ LO ≤ HI ≤ 1, or ``LOs,HIs`` sim seconds with
    0 ≤ LO ≤ HI; a one-line UserError otherwise."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 2:
        raise UserError(f"--window: expected LO,HI (e.g. 0.1,0.6 or 2s,8s), got {text!r}")
    units = {p.endswith("s") for p in parts}
    if len(units) != 1:
        raise UserError(f"--window: both ends in sim seconds (2s,8s) or both fractions "
                        f"(0.1,0.6), got {text!r}")
    seconds = units.pop()
    values = []
    for p in parts:
        num = p[:-1].strip() if seconds else p
        if not _NUMBER.match(num):
            raise UserError(f"--window: not a non-negative number: {p!r}")
        values.append(float(num))
    lo, hi = values
    if lo > hi:
        raise UserError(f"--window: LO {parts[0]} is after HI {parts[1]}")
    if not seconds and hi > 1:
        raise UserError(f"--window: fractions of the run are at most 1, got {parts[1]} "
                        f"(sim seconds: {parts[0]}s,{parts[1]}s)")
    return Window(lo, hi, seconds)


def parse_kinds(text: str) -> list[str]:
    """``--kill``: distinct names of :data:`KINDS`."""
    kinds: list[str] = []
    for part in text.split(","):
        part = part.strip()
        if part not in KINDS:
            raise UserError(f"--kill: unknown kind {part!r} (one of {', '.join(KINDS)})")
        if part in kinds:
            raise UserError(f"--kill: {part} listed twice")
        kinds.append(part)
    return kinds


@dataclass(frozen=True)
class Options:
    """The validated arguments."""

    config: SwarmConfig
    config_path: Path
    kinds: list[str]
    window: Window
    restart: str
    out: Path
    hang: bool = False
    """SIGSTOP, not SIGKILL"""


def validate(args: argparse.Namespace) -> Options:
    """The arguments checked (the config loaded, the output folder made); a one-line UserError
    naming the bad one."""
    from artpark_protocol.config import load_config

    kinds = parse_kinds(args.kill)
    window = parse_window(args.window)
    if args.trials > MAX_TRIALS:
        raise UserError(f"--trials: at most {MAX_TRIALS}, got {args.trials}")
    if args.kills_per_trial > MAX_KILLS:
        raise UserError(f"--kills-per-trial: at most {MAX_KILLS}, got {args.kills_per_trial}")
    config = load_config(args.config)
    if window.seconds and window.hi > config.sim.duration:
        raise UserError(f"--window: {window.hi:g}s is beyond the run's sim.duration "
                        f"{config.sim.duration:g} s")
    restart = args.restart or config.supervision.restart
    out = args.out or Path("runs") / (
        f"chaos-{config.swarm}-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: {exc.strerror or exc}") from None
    taken = sorted(p.name for p in out.glob("trial-*"))
    if taken:  # an earlier bench's run.json or recording.1.rrd would be taken for this one's
        raise UserError(f"--out {out}: holds {taken[0]} of an earlier run; give another folder")
    return Options(config, Path(args.config), kinds, window, restart, out.resolve(),
                   hang=args.hang)


# -- the draws --------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlannedKill:
    """One kill of a trial: when (sim seconds), which kind, and ``pick`` in [0, 1) choosing the
    instance among the live ones of that kind."""

    sim_time: float
    kind: str
    pick: float


def draw_kills(seed: int, trial: int, n: int, lo: float, hi: float,
               kinds: list[str]) -> list[PlannedKill]:
    """The ``n`` kills of trial ``trial``, in time order: from ``(seed, trial)`` alone."""
    rng = np.random.default_rng([seed, trial])
    times = lo + (hi - lo) * rng.random(n)
    which = rng.integers(0, len(kinds), size=n)
    picks = rng.random(n)
    order = np.argsort(times, kind="stable")
    return [PlannedKill(float(times[i]), kinds[int(which[i])], float(picks[i])) for i in order]


# -- run.json and the processes ---------------------------------------------------------------


def instances(run_info: dict[str, Any] | None) -> list[dict[str, Any]]:
    """``run.json``'s processes, each with a ``name`` (given, else its module or role), in the
    order listed; fields it lacks (``start``, ``end``, ``exit``) are None."""
    out = []
    for p in (run_info or {}).get("processes") or []:
        if not isinstance(p, dict) or not isinstance(p.get("pid"), int):
            continue
        name = p.get("name") or p.get("module") or p.get("role")
        out.append({"role": p.get("role"), "module": p.get("module"), "name": str(name),
                    "pid": p["pid"], "start": _float_or_none(p.get("start")),
                    "end": _float_or_none(p.get("end")), "exit": p.get("exit")})
    return out


def _float_or_none(x: Any) -> float | None:
    return float(x) if isinstance(x, int | float) and not isinstance(x, bool) else None


def count_restarts(procs: list[dict[str, Any]]) -> int:
    """Instances beyond the first of each name."""
    return len(procs) - len({p["name"] for p in procs})


def of_run(pid: int, run_dir: Path) -> bool:
    """Whether ``pid`` is a live (not zombie) process started for ``run_dir``: its command line
    names a launch file of that folder (a reused pid is never taken for one of ours)."""
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False
    return f"{run_dir}/launch/".encode() in raw


def choose_target(procs: list[dict[str, Any]], kill: PlannedKill, kinds: list[str],
                  alive: Callable[[int], bool]) -> dict[str, Any] | None:
    """The instance ``kill`` hits: among the live processes of its kind (the latest instance
    of each name, sorted by name) — of any of ``kinds`` when none of its kind lives — the one
    at ``pick``; None when nothing of those kinds lives."""
    latest: dict[str, dict[str, Any]] = {}
    for p in procs:
        latest[p["name"]] = p
    live = [p for p in latest.values() if p["end"] is None and alive(p["pid"])]
    for pool_kinds in ([kill.kind], kinds):
        pool = sorted((p for p in live if p["role"] in pool_kinds), key=lambda p: p["name"])
        if pool:
            return pool[min(int(kill.pick * len(pool)), len(pool) - 1)]
    return None


# -- what the run left ------------------------------------------------------------------------


def outcome_of(summary: dict[str, Any] | None, module_ids: list[str]
               ) -> tuple[str, list[str] | None]:
    """``(outcome, lost)``: ``full`` (every configured module in ``chain`` and none lost),
    ``reduced`` (``assembled`` — every module still alive in one chain — with a module lost:
    left out, or kept in the chain as a passive link), else ``not assembled``; ``lost`` the
    summary's list, None when it has none."""
    if summary is None:
        return "not assembled", None
    raw = summary.get("lost")
    lost = [str(m) for m in raw] if isinstance(raw, list) else None
    chain = summary.get("chain") or []
    if summary.get("assembled") and set(module_ids) <= set(chain) and not lost:
        return "full", lost
    if summary.get("assembled"):
        return "reduced", lost
    return "not assembled", lost


def verify_recording(path: Path) -> bool:
    """``python -m rerun rrd verify`` passes (CI=1: the rerun CLI sends no analytics)."""
    try:
        r = subprocess.run([sys.executable, "-m", "rerun", "rrd", "verify", str(path)],
                           capture_output=True, timeout=VERIFY_TIMEOUT,
                           env={**os.environ, "CI": "1"}, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        return False
    return r.returncode == 0


@dataclass
class SeenEvent:
    """A coordinator event as the bench saw it: its kind, step, sim time, and the wall time
    (unix epoch) it arrived."""

    kind: str
    step: int
    sim_time: float
    wall: float


def recovery_of(kill: dict[str, Any], procs: list[dict[str, Any]], events: list[SeenEvent]
                ) -> dict[str, Any]:
    """How a kill was recovered from: ``restart_after_s`` (the first later instance of the
    same name: its ``start`` − the kill's wall time), ``event``/``event_after_s`` (the first
    :data:`RECOVERY_EVENTS` coordinator event that arrived after the kill), and
    ``recovery_s``/``recovery_via``: the event when there is one, else the restart (None when
    neither is observed)."""
    out: dict[str, Any] = {"restart_after_s": None, "event": None, "event_after_s": None,
                           "recovery_s": None, "recovery_via": None}
    if not kill.get("killed"):
        return out
    t = kill["wall_time"]
    later = [p["start"] for p in procs if p["name"] == kill["target"] and p["pid"] != kill["pid"]
             and p["start"] is not None and p["start"] >= t]
    if later:
        out["restart_after_s"] = round(min(later) - t, 3)
    for ev in events:
        if ev.kind in RECOVERY_EVENTS and ev.wall >= t:
            out["event"], out["event_after_s"] = ev.kind, round(ev.wall - t, 3)
            break
    if out["event"] is not None:
        out["recovery_s"], out["recovery_via"] = out["event_after_s"], out["event"]
    elif out["restart_after_s"] is not None:
        out["recovery_s"], out["recovery_via"] = out["restart_after_s"], "restart"
    return out


# -- the bus ----------------------------------------------------------------------------------


class BusWatcher:
    """A passive observer on a swarm's bus with the launcher's credentials: the latest Tick
    (the sim time) and every coordinator event, with the wall time it arrived. It publishes
    nothing and declares no liveliness token. :meth:`close` it."""

    def __init__(self, config: SwarmConfig, credentials: Path, connect_timeout: float) -> None:
        import zenoh

        from artpark_protocol.checks import Bounds
        from artpark_protocol.keys import KeySpace
        from artpark_protocol.transport import open_session

        self.keys = KeySpace(config.swarm)
        self.bounds = Bounds.of(config)
        zcfg = config.zenoh.model_copy(update={
            "mode": "client", "credentials": credentials,
            "connect_timeout": min(connect_timeout, config.zenoh.connect_timeout)})
        self.session = open_session(zcfg)
        self.clock = self.session.declare_subscriber(self.keys.clock,
                                                     zenoh.handlers.RingChannel(1))
        self.events = self.session.declare_subscriber(self.keys.coordinator_event,
                                                      zenoh.handlers.FifoChannel(1 << 14))
        self.step = -1
        self.sim_time = 0.0
        self.seen: list[SeenEvent] = []
        self.done = False

    def poll(self) -> bool:
        """Take what arrived; True when anything did. A Tick must pass the run's header checks;
        an event only has to decode (kinds this code does not know yet count too)."""
        from artpark_protocol.checks import checked
        from artpark_protocol.messages import Event, Tick, decode

        got = False
        s = self.clock.try_recv()
        if s is not None:
            got = True
            try:
                msg = checked(str(s.key_expr), s.payload.to_bytes(), self.bounds)
            except ValueError:
                msg = None
            if isinstance(msg, Tick):
                self.step = max(self.step, msg.step)
                self.sim_time = max(self.sim_time, msg.sim_time)
        for _ in range(1000):
            s = self.events.try_recv()
            if s is None:
                break
            got = True
            now = time.time()
            try:
                ev = decode(str(s.key_expr), s.payload.to_bytes())
            except ValueError:
                continue
            if isinstance(ev, Event):
                self.seen.append(SeenEvent(ev.kind[:40], ev.step, ev.sim_time, now))
                self.done = self.done or ev.kind == "done"
        return got

    def close(self) -> None:
        for thing in (self.clock, self.events):
            try:
                thing.undeclare()
            except Exception:  # noqa: BLE001 - the hub may be gone
                pass
        try:
            self.session.close()
        except Exception:  # noqa: BLE001
            pass


# -- one trial --------------------------------------------------------------------------------


@dataclass
class Watch:
    """What a trial knows of its run while it goes: the bus session (or the estimate), the
    events seen (over every session), the sim time."""

    config: SwarmConfig
    credentials: Path
    rtf: float | None
    """the reference's sim time / loop wall time, for the estimate"""
    watcher: BusWatcher | None = None
    seen: list[SeenEvent] = field(default_factory=list)
    sim_time: float = 0.0
    step: int = -1
    """the last Tick seen on the bus (-1: none)"""
    source: str | None = None
    """bus | estimate"""
    stale: bool = False
    run_json_at: float | None = None
    _next_try: float = 0.0

    def poll(self, now: float) -> bool:
        """Open the session when due, take what arrived; True when anything did."""
        if self.run_json_at is None:
            return False
        if self.stale and self.watcher is not None:
            self.watcher.close()
            self.watcher = None
        if self.watcher is None and now >= self._next_try and self.source != "estimate":
            self._next_try = now + WATCH_RETRY
            try:
                self.watcher = BusWatcher(self.config, self.credentials, WATCH_RETRY)
                self.source, self.stale = "bus", False
            except Exception:  # noqa: BLE001 - zenoh.ZError: not (yet) reachable
                if self.source is None and now - self.run_json_at > WATCH_GIVE_UP:
                    self.source = "estimate"
        got = False
        if self.watcher is not None:
            got = self.watcher.poll()
            self.seen.extend(self.watcher.seen)
            self.watcher.seen.clear()
            self.sim_time = max(self.sim_time, self.watcher.sim_time)
            self.step = max(self.step, self.watcher.step)
        elif self.source == "estimate":
            self.sim_time = (now - self.run_json_at) * (self.rtf or 1.0)
        return got

    @property
    def done(self) -> bool:
        return any(e.kind == "done" for e in self.seen)

    def close(self) -> None:
        if self.watcher is not None:
            self.watcher.close()
            self.watcher = None


def read_json(path: Path) -> dict[str, Any] | None:
    """A JSON object from ``path``; None when it is missing or not (yet) valid."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def trial_config(config: SwarmConfig, restart: str) -> SwarmConfig:
    """The config of a trial: ``supervision.restart`` set."""
    sup = config.supervision.model_copy(update={"restart": restart})
    return config.model_copy(update={"supervision": sup})


def run_trial(index: int, config: SwarmConfig, restart: str, out: Path,
              plan: list[PlannedKill], kinds: list[str], *, timeout: float,
              rtf: float | None = None, hang: bool = False,
              on_status: Callable[[str], None] | None = None) -> dict[str, Any]:
    """One trial: ``up`` in ``out/trial-NN``, the kills of ``plan`` (``hang``: SIGSTOPs); its
    report (also written to ``trial-NN/chaos.json``)."""
    verb = "hung" if hang else "killed"
    folder = out / f"trial-{index:02d}"
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: {exc.strerror or exc}") from None
    cfg_path = folder / "chaos-config.json"
    cfg_path.write_text(trial_config(config, restart).model_dump_json(indent=2) + "\n")
    err_path = folder / "up.err"
    watch = Watch(config, folder / "secrets" / "launcher.cred", rtf)
    kills: list[dict[str, Any]] = []
    pending = list(plan)
    t0 = time.monotonic()
    deadline = t0 + timeout
    timed_out = False
    with open(folder / "up.out", "wb") as stdout, open(err_path, "wb") as stderr:
        proc = subprocess.Popen(
            [sys.executable, "-m", "artpark_swarm.cli", "up", str(cfg_path), "--out",
             str(folder), "--json"], stdin=subprocess.DEVNULL, stdout=stdout, stderr=stderr,
            start_new_session=True)  # Ctrl-C reaches it through us, once
    try:
        next_read, next_status = 0.0, 0.0
        while proc.poll() is None:
            now = time.monotonic()
            if now > deadline:
                timed_out = True
                break
            if watch.run_json_at is None and now >= next_read:
                next_read = now + 0.05
                if read_json(folder / "run.json") is not None:
                    watch.run_json_at = now
            got = watch.poll(now)
            if pending and watch.source is not None and (
                    watch.sim_time >= pending[0].sim_time or watch.done):
                killed = {k["pid"] for k in kills if k["killed"]}
                kills.append(execute_kill(pending.pop(0), folder, kinds, watch, killed,
                                          hang=hang))
            if on_status is not None and now >= next_status:
                next_status = now + 0.1
                on_status(_status(watch, kills, len(plan), verb))
            if not got:
                time.sleep(POLL)
        if on_status is not None:
            on_status(_status(watch, kills, len(plan), verb))
    except BaseException:  # Ctrl-C, SIGTERM: the trial's swarm is stopped, nothing left behind
        watch.close()
        stop_up(proc, STOP_GRACE)
        sweep_leftovers(instances(read_json(folder / "run.json")), folder)
        raise
    watch.close()
    stop_up(proc, STOP_GRACE)
    wall = time.monotonic() - t0
    for pk in pending:
        kills.append({"planned_sim_time": round(pk.sim_time, 3), "kind": pk.kind,
                      "target": None, "role": None, "pid": None, "sim_time": None,
                      "wall_time": None, "killed": False,
                      "note": "the run ended before" if not timed_out else "timed out"})
    return finish_trial(index, folder, config, kills, watch, proc.returncode, wall, timed_out)


def execute_kill(pk: PlannedKill, folder: Path, kinds: list[str], watch: Watch,
                 killed: set[int] | None = None, hang: bool = False) -> dict[str, Any]:
    """SIGKILL (``hang``: SIGSTOP) the target of ``pk`` (chosen from the current ``run.json``,
    never one of the pids ``killed`` before: a process may take a moment to die, and a hung one
    lives on until its launcher kills it); the kill's record."""
    killed = killed or set()
    rec: dict[str, Any] = {"planned_sim_time": round(pk.sim_time, 3), "kind": pk.kind,
                           "target": None, "role": None, "pid": None,
                           "sim_time": round(watch.sim_time, 3), "wall_time": None,
                           "killed": False, "note": None}
    if watch.done:
        rec["note"] = "the run ended before"
        return rec
    target = choose_target(instances(read_json(folder / "run.json")), pk, kinds,
                           lambda pid: pid not in killed and of_run(pid, folder))
    if target is None:
        rec["note"] = f"no live process of kind {', '.join(kinds)}"
        return rec
    rec.update(target=target["name"], role=target["role"], pid=target["pid"])
    rec["wall_time"] = time.time()
    try:
        os.kill(target["pid"], signal.SIGSTOP if hang else signal.SIGKILL)
        rec["killed"] = True
    except ProcessLookupError:
        rec["note"] = "already gone"
    if rec["killed"] and target["role"] == "coordinator":  # (hung: killed by its launcher)
        watch.stale = True  # its hub is gone: a resumed coordinator is a new one
    return rec


def _status(watch: Watch, kills: list[dict[str, Any]], planned: int, verb: str = "killed"
            ) -> str:
    """A short line on the progress bar: sim time, kills so far, the last coordinator event."""
    parts = [f"t {watch.sim_time:.2f} s" + ("~" if watch.source == "estimate" else "")
             if watch.source else "starting"]
    done = [k for k in kills if k["killed"]]
    if planned:
        parts.append(f"{len(done)}/{planned} {verb}" + (
            f" ({done[-1]['target']})" if done else ""))
    if watch.seen:
        parts.append(watch.seen[-1].kind)
    return " · ".join(parts)


def sweep_leftovers(procs: list[dict[str, Any]], folder: Path) -> list[str]:
    """Every process of ``procs`` still running for ``folder``: SIGKILLed (that pid only) and
    waited for; their names."""
    left = []
    for p in procs:
        if of_run(p["pid"], folder):
            left.append(p["name"])
            try:
                os.kill(p["pid"], signal.SIGKILL)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + LEFTOVER_WAIT
    while any(of_run(p["pid"], folder) for p in procs) and time.monotonic() < deadline:
        time.sleep(0.05)
    return left


def expected_steps(summary: dict[str, Any] | None, last_tick: int
                   ) -> tuple[int | None, str | None]:
    """The steps a run's recording should hold, and from what: the summary's ``steps`` when the
    coordinator reported a result (``summary``), else the last Tick seen on the bus + 1
    (``bus``: a coordinator that died reports nothing); (None, None) when neither is known."""
    steps = summary.get("steps") if summary else None
    if isinstance(steps, int) and not isinstance(steps, bool) and (
            steps > 0 or last_tick < 0):
        return steps, "summary"
    if last_tick >= 0:
        return last_tick + 1, "bus"
    return None, None


def _rounded(x: Any, digits: int = 6) -> Any:
    return round(x, digits) if isinstance(x, float) else x


def finish_trial(index: int, folder: Path, config: SwarmConfig, kills: list[dict[str, Any]],
                 watch: Watch, exit_code: int | None, wall: float, timed_out: bool
                 ) -> dict[str, Any]:
    """The report of a trial that has ended: from its run folder and what was seen."""
    run_info = read_json(folder / "run.json")
    procs = instances(run_info)
    left = sweep_leftovers(procs, folder)
    summary = read_json(folder / "summary.json")
    outcome, lost = outcome_of(summary, config.module_ids)
    for k in kills:
        k.update(recovery_of(k, procs, watch.seen))
    files = recording_files(folder)
    verified = [{"file": p.name, "verified": verify_recording(p)} for p in files]
    steps, basis = expected_steps(summary, watch.step)
    steps_missing: int | None = None
    ranges: list[list[int]] | None = None
    read_errors: list[str] = []
    if steps is not None and files:
        present, read_errors = recorded_steps(files)
        ranges = missing_ranges(present, steps)
        steps_missing = sum(b - a + 1 for a, b in ranges)
    elif steps == 0:
        steps_missing, ranges = 0, []
    finished = (run_info or {}).get("finished") or {}
    report = {
        "trial": index,
        "run_dir": str(folder),
        "exit_code": exit_code,
        "timed_out": timed_out,
        "reason": finished.get("reason"),
        "outcome": outcome,
        "assembled": bool(summary and summary.get("assembled")),
        "chain": (summary or {}).get("chain"),
        "lost": lost,
        "steps": steps,
        "steps_basis": basis,
        "sim_time": _rounded((summary or {}).get("sim_time") if basis != "bus"
                             else watch.sim_time),
        "wall_time": round(wall, 3),
        "loop_wall_time": finished.get("loop_wall_time"),
        "sim_time_source": watch.source,
        "kills": kills,
        "processes": len(procs),
        "restarts": count_restarts(procs) if run_info is not None else None,
        "recordings": verified,
        "recordings_verified": sum(v["verified"] for v in verified),
        "recordings_total": len(verified),
        "steps_missing": steps_missing,
        "steps_missing_ranges": ranges,
        "recording_read_errors": read_errors,
        "left_running": len(left),
        "left_running_names": left,
    }
    write_json(folder / "chaos.json", report)
    return report


def up_failed_on_input(report: dict[str, Any]) -> str | None:
    """The last line of a trial's ``up`` stderr when it exited 2 (its input was bad)."""
    if report["exit_code"] != 2:
        return None
    try:
        lines = Path(report["run_dir"], "up.err").read_text(errors="replace").strip()
    except OSError:
        lines = ""
    last = lines.splitlines()[-1] if lines else "no output"
    return last


# -- the report -------------------------------------------------------------------------------


def _median(xs: list[float]) -> float | None:
    return float(np.median(xs)) if xs else None


def total(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """The totals over the chaos trials (not the reference)."""
    kills = [k for t in trials for k in t["kills"]]
    recovered = [k["recovery_s"] for k in kills if k.get("recovery_s") is not None]
    restarts = [t["restarts"] for t in trials if t["restarts"] is not None]
    missing = [t["steps_missing"] for t in trials if t["steps_missing"] is not None]
    lost = [t["lost"] for t in trials if t["lost"] is not None]
    return {
        "trials": len(trials),
        "assembled_full": sum(t["outcome"] == "full" for t in trials),
        "assembled_reduced": sum(t["outcome"] == "reduced" for t in trials),
        "not_assembled": sum(t["outcome"] == "not assembled" for t in trials),
        "kills_planned": len(kills),
        "kills_done": sum(bool(k["killed"]) for k in kills),
        "lost_modules": sum(len(x) for x in lost) if lost else None,
        "restarts": sum(restarts) if restarts else None,
        "recovered": len(recovered),
        "recovery_median_s": _median(recovered),
        "recovery_max_s": max(recovered) if recovered else None,
        "recordings_verified": sum(t["recordings_verified"] for t in trials),
        "recordings_total": sum(t["recordings_total"] for t in trials),
        "steps_missing": sum(missing) if missing else None,
        "left_running": sum(t["left_running"] for t in trials),
        "timed_out": sum(bool(t["timed_out"]) for t in trials),
    }


def _na(x: Any, spec: str = "") -> str:
    return "n/a" if x is None else format(x, spec)


def _kills_cell(t: dict[str, Any]) -> str:
    if not t["kills"]:
        return "—"
    out = []
    for k in t["kills"]:
        if k["killed"]:
            out.append(f"{k['target']} @ {k['sim_time']:.2f} s")
        else:
            out.append(f"{k['target'] or k['kind']} missed")
    return ", ".join(out)


def _recovery_cell(t: dict[str, Any]) -> str:
    cells = [f"{k['recovery_s']:.2f} ({k['recovery_via']})" for k in t["kills"]
             if k.get("recovery_s") is not None]
    if cells:
        return ", ".join(cells)
    return "—" if not any(k["killed"] for k in t["kills"]) else "n/a"


COLUMNS = ("trial", "killed (sim time)", "outcome", "lost", "restarts", "recovery [s]",
           "recordings ok", "steps missing", "left running", "exit", "sim [s]", "wall [s]")


def table(report: dict[str, Any], title: str) -> Any:
    """The report as a rich Table: the reference, each trial, the total."""
    from rich.table import Table
    from rich.text import Text

    verb = "hung" if report.get("signal") == "SIGSTOP" else "killed"
    t = Table(title=Text(title))
    for col in COLUMNS:
        t.add_column(Text(col.replace("killed", verb)),
                     no_wrap=col in ("killed (sim time)", "outcome"),
                     justify="left" if col in ("killed (sim time)", "outcome", "lost",
                                               "recovery [s]") else "right")
    rows = ([report["reference"]] if report["reference"] else []) + report["trials"]
    for r in rows:
        name = f"{r['trial']} (ref)" if r is report["reference"] else str(r["trial"])
        lost = "n/a" if r["lost"] is None else (", ".join(r["lost"]) or "—")
        t.add_row(*(Text(c) for c in (
            name, _kills_cell(r), r["outcome"] + (" (timed out)" if r["timed_out"] else ""),
            lost, _na(r["restarts"]), _recovery_cell(r),
            f"{r['recordings_verified']}/{r['recordings_total']}", _na(r["steps_missing"]),
            str(r["left_running"]), _na(r["exit_code"]), _na(r["sim_time"], ".2f"),
            f"{r['wall_time']:.1f}")))
    s = report["total"]
    rec = ("n/a" if s["recovery_median_s"] is None else
           f"median {s['recovery_median_s']:.2f}, max {s['recovery_max_s']:.2f} "
           f"({s['recovered']}/{s['kills_done']})")
    t.add_section()
    t.add_row(*(Text(c) for c in (
        "total", f"{s['kills_done']}/{s['kills_planned']} {verb}",
        f"{s['assembled_full']} full / {s['assembled_reduced']} reduced / "
        f"{s['not_assembled']} not", _na(s["lost_modules"]), _na(s["restarts"]), rec,
        f"{s['recordings_verified']}/{s['recordings_total']}", _na(s["steps_missing"]),
        str(s["left_running"]), "", "", "")))
    return t


# -- the command ------------------------------------------------------------------------------


def run(args: argparse.Namespace) -> int:
    opts = validate(args)
    from rich.console import Console
    from rich.markup import escape
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    err = Console(stderr=True)
    config = opts.config
    reference: dict[str, Any] | None = None
    trials: list[dict[str, Any]] = []
    t0 = time.monotonic()
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                      TimeElapsedColumn(), TextColumn("{task.fields[last]}"), console=err,
                      transient=False) as bar:
            task = bar.add_task("trials", total=args.trials + (0 if opts.window.seconds else 1),
                                last="")

            def status(text: str) -> None:
                bar.update(task, last=escape(text))

            def one(index: int, plan: list[PlannedKill], rtf: float | None,
                    label: str) -> dict[str, Any]:
                bar.update(task, description=label, last="starting")
                r = run_trial(index, config, opts.restart, opts.out, plan, opts.kinds,
                              timeout=args.trial_timeout, rtf=rtf, hang=opts.hang,
                              on_status=status)
                bad = up_failed_on_input(r)
                if bad is not None:
                    raise UserError(f"trial {index}: artpark-swarm up exited with code 2: "
                                    f"{bad}")
                bar.advance(task)
                bar.console.print(trial_line(r), markup=False, highlight=False,
                                  soft_wrap=True)
                return r

            rtf = None
            if not opts.window.seconds:
                reference = one(0, [], None, "reference (undisturbed)")
                ref_sim = reference["sim_time"]
                if not ref_sim:
                    err.print(f"artpark-swarm chaos: the undisturbed reference run ended "
                              f"without sim time ({reference['reason']}); see "
                              f"{reference['run_dir']}", markup=False, soft_wrap=True)
                    return 1
                loop = reference["loop_wall_time"]
                rtf = ref_sim / loop if loop else None
            lo, hi = opts.window.sim_range(reference["sim_time"] if reference else None)
            for k in range(1, args.trials + 1):
                plan = draw_kills(args.seed, k, args.kills_per_trial, lo, hi, opts.kinds)
                trials.append(one(k, plan, rtf, f"trial {k}/{args.trials}"))
    finally:
        signal.signal(signal.SIGTERM, previous)
    wall = time.monotonic() - t0
    report = {
        "config": str(opts.config_path), "swarm": config.swarm, "seed": args.seed,
        "kill": opts.kinds, "kills_per_trial": args.kills_per_trial, "restart": opts.restart,
        "signal": "SIGSTOP" if opts.hang else "SIGKILL",
        "window": {**opts.window.to_dict(), "sim_lo": round(lo, 3), "sim_hi": round(hi, 3)},
        "out": str(opts.out), "wall_seconds": round(wall, 1),
        "reference": reference, "trials": trials, "total": total(trials),
    }
    verb = "hang" if opts.hang else "kill"
    title = (f"chaos: {opts.config_path}, {args.trials} trial(s), {verb} {','.join(opts.kinds)} "
             f"x{args.kills_per_trial} in {lo:.2f}-{hi:.2f} s sim, restart {opts.restart}, "
             f"seed {args.seed}, {wall:.0f} s")
    tab = table(report, title)
    Console(stderr=args.json, width=max(160, err.width)).print(tab)
    write_json(opts.out / "chaos.json", report)
    with open(opts.out / "table.txt", "w") as f:
        Console(file=f, width=180, no_color=True).print(tab)
    err.print(f"wrote chaos.json, table.txt and trial-NN/ to {opts.out}", markup=False)
    if args.json:
        sys.stdout.write(json.dumps(report) + "\n")
    return 0 if all(t["outcome"] in ("full", "reduced") for t in trials) else 1


def trial_line(r: dict[str, Any]) -> str:
    """One line per finished trial, above the progress bar."""
    name = "reference" if not r["kills"] and r["trial"] == 0 else f"trial {r['trial']}"
    return (f"{name}: {_kills_cell(r)} -> {r['outcome']}; restarts {_na(r['restarts'])}; "
            f"recordings {r['recordings_verified']}/{r['recordings_total']} ok; steps missing "
            f"{_na(r['steps_missing'])}; left running {r['left_running']}; "
            f"{r['wall_time']:.1f} s")


def _terminate(signum: int, frame: object) -> None:
    """SIGTERM → KeyboardInterrupt: the running trial is stopped (:func:`_stop`), not
    orphaned."""
    raise KeyboardInterrupt
