"""Hostile input on a live swarm's bus, from every role's credentials in turn.

:func:`fuzz_run` starts a real swarm (``artpark-swarm up``, real processes, real zenoh on
loopback), waits until it is stepping, and then, from a session holding the credentials of each
role — every module, the recorder, the launcher — sends garbage (:func:`garbage`: random bytes,
random JSON, mutated valid messages) and well-formed hostile messages (:func:`hostile`: valid
models with absurd numbers, unknown ids, far-off steps or the live step, markup in text) to every
key of the swarm that carries a payload; it also tries to connect without credentials (and
again once a killed hub's successor has resumed). The attack begins once the swarm steps, or at
a given step (``at_step``: a chain's drive, say, whose followers listen to their leaders'
motion). With ``kill`` one process is SIGKILLed halfway through the middle role's flood, which
goes on until ``up`` has restarted it and the run has stepped on (:class:`_Kill`): the
coordinator — the hub; the sessions reconnect by themselves, as the modules' do, so the flood
meets the new coordinator from its first moment, while it asks the modules for their status and
resumes the run — the recorder (it resumes its recording) or a module (it asks for its last
state). An observer session records what got
through where the role may not publish (a leak). The result is compared with an undisturbed run
of the same config and seed (:func:`clean_run`): same chain, same docks (:func:`comparable`).
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from artpark_protocol.config import SwarmConfig
from artpark_protocol.ids import COORDINATOR, LAUNCHER, RECORDER
from artpark_protocol.keys import (
    ASSIGN,
    CHAIN,
    CLOCK,
    COORDINATOR_EVENT,
    MOTION,
    PROGRESS,
    KeySpace,
)
from artpark_protocol.messages import (
    Assignment,
    Chain,
    Event,
    ModuleState,
    Motion,
    Progress,
    RobotView,
    Telemetry,
    Tick,
    TruthView,
    decode,
    encode,
)
from artpark_protocol.transport import open_session
from artpark_swarm.chaos import STOP_GRACE, count_restarts, instances, of_run
from artpark_swarm.supervisor import stop_up

UNAUTHENTICATED = "unauthenticated"
RESTARTED_HUB_UNAUTHENTICATED = "unauthenticated, restarted hub"
RESUMED_STEPS = 20
"""With a process killed mid-flood: the flood goes on until the run stepped this far beyond the
step at which its replacement was started (:class:`_Kill`)."""


@dataclass
class RoleReport:
    """What one role sent and what of it got where it may not."""

    role: str
    connected: bool
    sent: int = 0
    leaked: int = 0
    leaks: list[str] = field(default_factory=list)


def target_keys(keys: KeySpace, modules: list[str]) -> list[str]:
    """Every key of the swarm that carries a payload."""
    out = [keys.clock, keys.coordinator_event, keys.chain, keys.progress]
    for m in modules:
        out += [keys.state(m), keys.telemetry(m), keys.motion(m), keys.module_event(m),
                keys.assign(m)]
    return out


def may_publish(role: str, key: str, keys: KeySpace) -> bool:
    """The access-control table (:mod:`artpark_protocol.security`): a module its own keys,
    the recorder its progress."""
    k = keys.parse(key)
    if k.topic == PROGRESS:
        return role == RECORDER
    return role not in (RECORDER, LAUNCHER, UNAUTHENTICATED) and k.sender == role


def garbage(rng: np.random.Generator, valid: list[bytes]) -> bytes:
    """One garbage payload: random bytes, random JSON, or a valid message mutated."""
    kind = int(rng.integers(0, 5))
    if kind == 0:
        return bytes(rng.integers(0, 256, int(rng.integers(0, 200)), dtype=np.uint8))
    if kind == 1:
        pool: list[Any] = [None, True, -1, 0, 2**64, 1e308, "x" * 50, [], {}, [1, [2, [3]]]]
        return json.dumps(pool[int(rng.integers(0, len(pool)))]).encode()
    base = json.loads(valid[int(rng.integers(0, len(valid)))])
    if kind == 2 and base:  # drop a field
        base.pop(list(base)[int(rng.integers(0, len(base)))])
    elif kind == 3:  # a field of the wrong type
        k = list(base)[int(rng.integers(0, len(base)))]
        base[k] = [None, "nope", -7, {"a": 1}, [0] * 9][int(rng.integers(0, 5))]
    else:  # truncated
        raw = json.dumps(base).encode()
        return raw[: int(rng.integers(0, max(1, len(raw))))]
    return json.dumps(base).encode()


def hostile(rng: np.random.Generator, config: SwarmConfig, sender: str, key: str,
            live: int | None = None) -> bytes:
    """One well-formed hostile message for ``key`` (it passes decode's shape checks): absurd
    numbers, unknown or self-referring ids, steps far from the clock — or, given ``live`` (the
    newest tick seen), at that step and the next too — markup in its text."""
    keys = KeySpace(config.swarm)
    k = keys.parse(key)
    steps = [0, 1, 10**9, 2**62, 2**63 - 1]
    step = int(rng.choice(steps if live is None else [*steps, live, live + 1]))
    t = float(rng.choice([0.0, 1e9, 1e308, step * config.sim.control_period]))
    h = {"swarm": config.swarm, "module": k.sender, "step": step, "sim_time": t}
    ids = [*config.module_ids, "zzz", sender]
    who = str(rng.choice(ids))
    x = float(rng.choice([1e308, -1e308, 1e12, math.nan, 0.0]))
    if k.topic == CLOCK:
        msg: Any = Tick(**h)
    elif k.topic == ASSIGN:
        msg = Assignment(**h, to=k.member, task=str(rng.choice(["idle", "dock", "hold"])),
                         leader=str(rng.choice([k.member, "zzz", *config.module_ids])))
    elif k.topic == CHAIN:
        msg = Chain(**h, head=who, links=[(who, "zzz"), (who, who)], order=[who, "zzz"])
    elif k.topic == COORDINATOR_EVENT:
        msg = Event(**h, kind=str(rng.choice(["done", "docked", "fault"])),
                    text="[/] [bold]forged[/bold", data={"assembled": True, "chain": ["zzz"]})
    elif k.topic == "state":
        msg = ModuleState(**h, q=[x, x, x, x] if not math.isnan(x) else [0.0, 0.0, 0.0, 0.0],
                          phase=str(rng.choice(["docked", "docking", "idle"])), leader=who,
                          docked_to=str(rng.choice([who, "zzz"])))
    elif k.topic == MOTION:
        q0 = [float(v) for v in config.module(k.sender).q0()] if k.sender in config.module_ids \
            else [0.0] * 4
        fast = float(rng.choice([0.0 if math.isnan(x) else x, 1e8, -5.0, 1.0]))
        msg = Motion(**h, q=q0, rear=[fast, float(rng.choice([0.0, -fast, 1e8]))])
    elif k.topic == PROGRESS:
        msg = Progress(**h)
    elif k.topic == "telemetry":
        msg = Telemetry(**h, truth=TruthView(target_frame=[x, x, x], e=x),
                        robot=RobotView(estimate=[x, x, x, x], v=x, controller="[bold]x"))
    else:  # a module's event
        msg = Event(**h, kind=str(rng.choice(["docked", "done", "stopped"])),
                    text="[/] [red]forged", data={"leader": "zzz", "position_error": x})
    return encode(msg)


def _valid_samples(config: SwarmConfig) -> list[bytes]:
    m = config.module_ids[0]
    h = {"swarm": config.swarm, "step": 1, "sim_time": config.sim.control_period}
    return [encode(ModuleState(**h, module=m, q=[0.0, 0.0, 0.0, 0.0], phase="idle")),
            encode(Tick(**h, module=COORDINATOR)),
            encode(Assignment(**h, module=COORDINATOR, to=m, task="idle")),
            encode(Event(**h, module=COORDINATOR, kind="joined", text="x"))]


def up_command(config_path: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "artpark_swarm.cli", "up", str(config_path), "--out",
            str(out), "--json", *extra]


def clean_run(config_path: Path, out: Path, timeout: float = 300.0) -> dict[str, Any]:
    """The undisturbed summary of ``config_path``."""
    r = subprocess.run(up_command(config_path, out), capture_output=True, text=True,
                       timeout=timeout)
    if r.returncode != 0:
        raise RuntimeError(f"the undisturbed run failed: {r.stderr.strip()[-300:]}")
    return json.loads(r.stdout)


def comparable(summary: dict[str, Any], killed: dict[str, Any] | None = None) -> dict[str, Any]:
    """What must not change under attack: chain, docks, faults, steps. With a process
    ``killed`` (a report's ``killed``) its own ``left`` fault is not counted, and for a module
    neither are docks and steps: a restarted module takes up its body's last state, not its
    estimator's memory, so it docks later (the chain must still be the same)."""
    faults = summary.get("faults")
    if killed is not None and faults is not None:
        faults = [f for f in faults if (f.get("module"), f.get("kind")) != (killed["name"], "left")]
    out = {"assembled": summary.get("assembled"), "chain": summary.get("chain"),
           "steps": summary.get("steps"), "docks": summary.get("docks"), "faults": faults}
    if killed is not None and killed["kind"] == "module":
        del out["steps"], out["docks"]
    return out


def _wait(cond: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out waiting for {what}")
        time.sleep(0.05)


def _session(config: SwarmConfig, credentials: Path | None, timeout: float = 5.0) -> Any:
    z = config.zenoh.model_copy(update={"credentials": credentials, "connect_timeout": timeout})
    return open_session(z)


def _unauthenticated(config: SwarmConfig, name: str) -> RoleReport:
    """Whether a session without credentials gets in (it must not)."""
    import zenoh

    try:
        _session(config, None, timeout=1.0).close()
        return RoleReport(name, connected=True)
    except zenoh.ZError:
        return RoleReport(name, connected=False)


KILLABLE: tuple[str, ...] = (COORDINATOR, RECORDER, "module")
"""What :func:`fuzz_run` may kill mid-flood (``module``: the middle one of the config)."""


class _Kill:
    """One process of the run SIGKILLed mid-flood, and its way back. ``up`` restarts it; it is
    back once a later instance of it is in ``run.json`` and the clock has gone
    :data:`RESUMED_STEPS` steps beyond the step then — and, for the recorder, beyond the step
    of the kill plus ``supervision.recorder_lag`` (the clock runs on that far without it)."""

    def __init__(self, kind: str, config: SwarmConfig, out: Path, timeout: float) -> None:
        if kind not in KILLABLE:
            raise ValueError(f"kill: {kind!r} is none of {', '.join(KILLABLE)}")
        self.kind, self.out, self.timeout = kind, out, timeout
        ids = config.module_ids
        self.name = ids[len(ids) // 2] if kind == "module" else kind
        self.lag = config.supervision.recorder_lag if kind == RECORDER else 0
        self.pid: int | None = None
        self.step = 0
        self.back_after: float | None = None
        self._t = 0.0
        self._instances = 0
        self._replaced_at: int | None = None

    def _mine(self) -> list[dict[str, Any]]:
        run = json.loads((self.out / "run.json").read_text())
        return [p for p in instances(run) if p["name"] == self.name]

    def fire(self, step: int) -> None:
        """SIGKILL the live instance (checked to be this run's process) at clock step ``step``."""
        mine = self._mine()
        live = [p for p in mine if p["end"] is None and of_run(p["pid"], self.out)]
        if not live:
            raise RuntimeError(f"no live {self.name} to kill")
        os.kill(live[-1]["pid"], signal.SIGKILL)
        self.pid, self.step, self._t = live[-1]["pid"], step, time.monotonic()
        self._instances = len(mine)

    @property
    def pending(self) -> bool:
        """Killed and not back yet."""
        return self.pid is not None and self.back_after is None

    def poll(self, step: int) -> None:
        """Note whether it is back, at clock step ``step``; RuntimeError beyond the timeout."""
        if not self.pending:
            return
        if self._replaced_at is None:
            if len(self._mine()) > self._instances:
                self._replaced_at = step
        elif step > max(self._replaced_at, self.step + self.lag) + RESUMED_STEPS:
            self.back_after = round(time.monotonic() - self._t, 2)
            return
        if time.monotonic() - self._t > self.timeout:
            raise RuntimeError(f"the killed {self.name} was not back within {self.timeout:g} s")

    def record(self) -> dict[str, Any] | None:
        """The report's ``killed`` (None: nothing killed)."""
        if self.pid is None:
            return None
        return {"kind": self.kind, "name": self.name, "pid": self.pid, "step": self.step,
                "back_after": self.back_after}


def _roles(config: SwarmConfig) -> Iterator[str]:
    yield from config.module_ids
    yield RECORDER
    yield LAUNCHER


class _Clock:
    """The newest tick's step, heard on a session of its own (``step``: 0 before the first)."""

    def __init__(self, config: SwarmConfig, credentials: Path) -> None:
        self.step = 0
        self._session = _session(config, credentials)
        self._session.declare_subscriber(KeySpace(config.swarm).clock, self._on_tick)

    def _on_tick(self, sample: Any) -> None:
        try:
            step = decode(str(sample.key_expr), sample.payload.to_bytes()).step
        except ValueError:
            return  # (garbage on the clock key, had the access control let any through)
        self.step = max(self.step, min(step, 2**62))

    def close(self) -> None:
        self._session.close()


def fuzz_run(config: SwarmConfig, config_path: Path, out: Path, *, n_garbage: int,
             n_hostile: int, seed: int, realtime: float = 1.0, timeout: float = 300.0,
             at_step: int = 0, live: bool = False,
             kill: str | None = None) -> dict[str, Any]:
    """Run the swarm under attack; the report (see the module doc). The attack starts once the
    clock has passed ``at_step``; ``live``: hostile messages may also carry the live step (and
    the next) — from a module's credentials on its own keys that is a faulty module, which may
    change the result but must crash nothing. ``kill`` (one of :data:`KILLABLE`): that process
    is killed halfway through the middle role's flood (the report's ``killed``: its name, pid,
    the step then and the wall seconds until it was back; ``restarts``: the run's restarts)."""
    import zenoh

    rng = np.random.default_rng(seed)
    keys = KeySpace(config.swarm)
    targets = target_keys(keys, config.module_ids)
    valid = _valid_samples(config)
    up = subprocess.Popen(up_command(config_path, out, "--realtime", str(realtime)),
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          start_new_session=True)  # (its group: killed whole, should it hang)
    reports: list[RoleReport] = []
    killing = _Kill(kill, config, out, timeout) if kill is not None else None
    wall0 = time.monotonic()
    try:
        log = out / "logs" / "coordinator.log"
        _wait(lambda: (log.exists() and "chain plan" in log.read_text()) or up.poll() is not None,
              120, "the swarm to start")
        time.sleep(1.0)  # on purpose: the attack comes mid-run, once the steps are under way
        secrets = out / "secrets"
        clock = _Clock(config, secrets / f"{LAUNCHER}.cred")
        _wait(lambda: clock.step > at_step or up.poll() is not None, timeout,
              f"step {at_step}")
        reports.append(_unauthenticated(config, UNAUTHENTICATED))
        with _session(config, secrets / f"{LAUNCHER}.cred") as observer:
            seen = observer.declare_subscriber(keys.all, zenoh.handlers.FifoChannel(1 << 20))
            roles = list(_roles(config))
            kill_in = roles[len(roles) // 2] if killing is not None else None
            n = n_garbage + n_hostile
            for role in roles:
                rep = RoleReport(role, connected=True)
                sent: set[bytes] = set()
                with _session(config, secrets / f"{role}.cred") as s:
                    i = 0
                    while i < n or (killing is not None and killing.pending
                                    and up.poll() is None):  # (no longer once the run ended)
                        if killing is not None and role == kill_in and i == n // 2:
                            killing.fire(clock.step)
                        key = targets[int(rng.integers(0, len(targets)))]
                        allowed = may_publish(role, key, keys)
                        # (the live step only where the access control lets the role through:
                        # elsewhere it could only make a payload a real process sends too —
                        # a Progress is all header — and pass for a leak)
                        payload = (garbage(rng, valid) if i % n < n_garbage
                                   else hostile(rng, config, role, key,
                                                live=clock.step if live and allowed else None))
                        s.put(key, payload)
                        if not allowed:
                            sent.add(payload)
                        rep.sent += 1
                        if i % 200 == 199:
                            time.sleep(0.01)  # a flood, not a denial of service
                            if killing is not None:
                                killing.poll(clock.step)
                        i += 1
                time.sleep(0.5)  # let the last ones arrive before judging
                while (sample := seen.try_recv()) is not None:
                    key = str(sample.key_expr)
                    if not may_publish(role, key, keys) and sample.payload.to_bytes() in sent:
                        rep.leaked += 1
                        rep.leaks.append(key)
                reports.append(rep)
        if kill == COORDINATOR:  # the restarted hub must shut strangers out as the first did
            reports.append(_unauthenticated(config, RESTARTED_HUB_UNAUTHENTICATED))
        clock.close()
        stdout, stderr = up.communicate(timeout=timeout)
    finally:
        stop_up(up, STOP_GRACE)  # (SIGTERM: up stops its swarm; else its whole group killed)
    summary = json.loads(stdout) if stdout.strip() else {}
    return {"summary": summary, "exit_code": up.returncode, "stderr": stderr[-500:],
            "roles": reports, "processes": process_report(out, may_fail=live),
            "killed": killing.record() if killing is not None else None,
            "restarts": count_restarts(instances(json.loads((out / "run.json").read_text()))),
            "wall_time": time.monotonic() - wall0}


_DROPS = re.compile(r"dropped (?:message )?#?(\d+)")


def process_report(out: Path, *, may_fail: bool = False) -> dict[str, dict[str, Any]]:
    """Per process of the run: exit code, whether it crashed (a traceback or an exit code but 0
    and None; with ``may_fail`` 1 too — the run not assembled, a phase failed, no hub: the
    outcome of a faulty member, not a crash), and the highest drop count it logged."""
    ok_codes = (0, 1, None) if may_fail else (0, None)
    run = json.loads((out / "run.json").read_text())
    codes = run.get("finished", {}).get("exit_codes", {})
    rep = {}
    for f in sorted((out / "logs").glob("*.log")):
        text = f.read_text(errors="replace")
        counts = [int(x) for x in _DROPS.findall(text)]
        code = codes.get(f.stem)
        rep[f.stem] = {"exit_code": code, "crashed": "Traceback" in text or code not in ok_codes,
                       "dropped": max(counts) if counts else 0}
    return rep


def left_running(out: Path) -> list[int]:
    """Pids of the run still alive (there should be none)."""
    run = json.loads((out / "run.json").read_text())
    alive = []
    for p in run.get("processes", []):
        try:
            os.kill(p["pid"], 0)
            alive.append(p["pid"])
        except ProcessLookupError:
            pass
    return alive
