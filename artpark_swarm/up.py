"""``artpark-swarm up``: start a whole swarm, show its progress, collect its summary.

The run folder gets ``config.json`` (the effective config every child reads), ``secrets/``
(every member's credentials and the hub's dictionary, mode 0600), ``launch/`` (each child's
launch file), ``logs/`` (each child's output), ``run.json`` (every process
{role, module, pid} as soon as they are started; at the end also why the run finished),
``recording.rrd`` and ``summary.json`` — built from the coordinator's ``done`` event alone
(:mod:`artpark_swarm.summary`). While the run goes, the launcher listens on the bus
(:class:`artpark_swarm.progress.Listener`) and shows a live table on stderr (or, when stderr
is not a terminal, one line per coordinator event).

When the coordinator ends, the others follow (they exit on its ``done``); whoever is still
running after a grace period — the recorder gets a longer one: it may still be working through
its backlog — is terminated, then killed. Ctrl-C / SIGTERM: every child gets
SIGTERM at once (the recorder closes its recording, so the .rrd keeps its footer), then SIGKILL
after a deadline — no process is left behind.

A child that fails before the run is under way (:func:`failed_before_start`) ends the run at
once: every child is stopped and the last line of that child's log reported (exit code 2 when
it said the input was bad, else 1). Once the run is under way, a child that dies (killed, or
failed) is started again by the restart policy of ``supervision``
(:class:`~artpark_swarm.supervisor.Supervisor`): a module resumes where it stood, a coordinator
takes the run over, a recorder continues the recording in a new file; a module the
coordinator reports stalled is killed first, and so is a coordinator whose hub stopped
answering (its token gone, its process alive: hung). ``run.json`` lists every process
instance.
"""

from __future__ import annotations

import datetime as _dt
import signal
import sys
import time
import uuid
from pathlib import Path
from typing import Any

from artpark_protocol.config import SwarmConfig
from artpark_protocol.errors import UserError
from artpark_protocol.ids import COORDINATOR, LAUNCHER
from artpark_protocol.launch import LEAVE_TIMEOUT, CoordinatorLaunch, Launch, RecorderLaunch
from artpark_protocol.messages import FaultRecord, RunResult
from artpark_protocol.runtime import StopFlag, write_json
from artpark_swarm.forkserver import ForkServer
from artpark_swarm.progress import EVENT_LINES, Listener, Progress
from artpark_swarm.recordings import (
    missing_ranges,
    next_recording,
    recorded_steps,
    recording_files,
    repair,
    verify,
)
from artpark_swarm.summary import CPU_ROLES, build_summary, print_summary, result_of
from artpark_swarm.supervisor import (
    Child,
    Supervisor,
    claim_hub_ports,
    last_log_line,
    make_secrets,
    start_swarm,
    stop_children,
    wait_all,
    wait_working,
)

GRACE = 15.0
"""Wall seconds the others get to exit once the coordinator has ended."""
RECORDER_GRACE = 300.0
"""... and the recorder, which may still be working through its backlog (measured: 26 s
behind the run at 16 modules on 2 cores; stopped after 15 s, it lost the last 146 steps)."""
HUNG_STILL = 5.0
"""Wall seconds a process's main thread may not run (:meth:`Child.still_for`: stopped, or
blocked in a deadlock; its longest honest wait, a resuming coordinator's status query, is
3 s) before the launcher takes it for hung and kills it: the coordinator while the run goes
(it is then restarted like one that died), the recorder while the launcher waits for it to
finish its recording (which is then cut)."""
HUNG_HUB = 2.0
"""Wall seconds the coordinator's process may live on after its token went (zenoh's lease:
its hub stopped answering) before the launcher takes it for hung and kills it — it is then
restarted like one that died."""
DONE_EXIT = LEAVE_TIMEOUT + 10.0
"""Wall seconds the coordinator may take to exit after its ``done`` (it waits up to
``LEAVE_TIMEOUT`` for the others to leave) before the launcher takes it for hung and kills it
(the result is in: it is not restarted)."""
LISTEN_ATTEMPT = 0.5
"""Wall seconds of one attempt of the launcher to reach the hub (it retries while the
coordinator runs, up to ``sim.join_timeout``)."""


def default_run_dir(config: SwarmConfig) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{config.swarm}-{stamp}"


def run_up(config: SwarmConfig, config_path: Path, *, out: Path | None = None,
           as_json: bool = False, spawn: bool = False, viewer_url: str | None = None) -> int:
    """The whole ``up`` command once the config is valid; the exit code. The hub's ports are
    claimed for the whole run (:func:`~artpark_swarm.supervisor.claim_hub_ports`)."""
    with claim_hub_ports(config, config_path):
        return _run(config, config_path, out=out, as_json=as_json, spawn=spawn,
                    viewer_url=viewer_url)


def _run(config: SwarmConfig, config_path: Path, *, out: Path | None, as_json: bool,
         spawn: bool, viewer_url: str | None) -> int:
    from rich.console import Console

    err = Console(stderr=True)
    run_dir = out or default_run_dir(config)
    cfg_path = run_dir / "config.json"
    try:
        (run_dir / "logs").mkdir(parents=True, exist_ok=True)
        cfg_path.write_text(config.model_dump_json(indent=2) + "\n")
    except OSError as exc:
        raise UserError(f"--out {run_dir}: {exc.strerror or exc}") from None
    recording = run_dir / "recording.rrd"
    t0 = time.monotonic()
    started = _dt.datetime.now().isoformat(timespec="seconds")
    children: list[Child] = []
    progress = Progress(config)
    failed: Child | None = None
    sup: Supervisor | None = None
    run_info: dict[str, Any] = {}
    listener: list[Listener] = []
    cpu_marks: dict[str, float] = {}
    secrets = make_secrets(config, run_dir)
    recording_id = str(uuid.uuid4())
    server: ForkServer | None = None
    forks_cpu: float | None = None

    with StopFlag() as stop:
        try:
            server = ForkServer.start(run_dir)  # (it imports while this goes on)
            start_swarm(config, cfg_path, run_dir, children, secrets, spawn=spawn,
                        viewer_url=viewer_url, recording_id=recording_id,
                        forks=server)
            try:  # the coordinator waits for the listener's token before the first step
                li = open_listener(config, secrets.of(LAUNCHER), children[0], stop,
                                   telemetry=err.is_terminal)  # (only the table shows it)
            except Exception as exc:  # noqa: BLE001 - zenoh.ZError: the run cannot start
                err.print(f"artpark-swarm up: cannot listen on the bus ({exc})", markup=False)
            else:
                if li is not None:
                    listener.append(li)
            sup = Supervisor(config, run_dir, children, forks=server)
            run_info = {
                "swarm": config.swarm, "config": str(config_path), "started": started,
                "run_dir": str(run_dir), "recording_id": recording_id,
                "processes": sup.records(),
            }
            write_json(run_dir / "run.json", run_info)
            if not as_json:
                err.print(f"run folder {run_dir}; {len(children)} processes", markup=False)
            external = [m.id for m in config.modules if m.external]
            if external:
                err.print(f"waiting for external module(s) {', '.join(external)}: "
                          f"artpark-swarm module {cfg_path} --id ID --credentials "
                          f"{secrets.folder}/ID.cred --connect {config.zenoh.listen[0]}",
                          markup=False)
            failed = watch(children[0], listener[0] if listener else None, progress, stop, err,
                           children=children, sup=sup, run_info=run_info,
                           cpu_marks=cpu_marks)
        finally:
            for li in listener:
                li.close()
            try:
                if not stop and failed is None and not (sup is not None
                                                        and "coordinator" in sup.lost):
                    wait_all([ch for ch in children if ch.role != "recorder"], GRACE)
                    # the recorder works through what it has received (it may lag the run by
                    # many seconds on a loaded machine) and exits by itself once the bus is
                    # quiet after 'done': a SIGTERM now would lose the tail of the recording
                    for ch in [ch for ch in children if ch.role == "recorder"]:
                        if not wait_working(ch, RECORDER_GRACE, HUNG_STILL):
                            ch.signal(signal.SIGKILL)
                            err.print(f"artpark-swarm up: the recorder did not run for "
                                      f"{HUNG_STILL:g} s after the run (hung): killed; its "
                                      f"recording is cut", markup=False, soft_wrap=True)
            finally:
                stop_children(children)
                for ch in children:
                    ch.log.close()
                if server is not None:
                    forks_cpu = server.close()
    wall = time.monotonic() - t0
    interrupted = bool(stop)
    if sup is not None:
        sup.poll(True, lambda ch: ch.spec)  # note the last ends
        run_info["processes"] = sup.records()
    result = result_of(progress.done)
    if result is None and sup is not None and "coordinator" in sup.lost:
        result = from_ledger(progress, "coordinator lost",
                             "the coordinator was lost and not restarted")
    elif result is None and interrupted and progress.started:
        result = from_ledger(progress, "interrupted", "interrupted before the coordinator's "
                                                      "result came")
    if result is not None:
        reason = result.reason
    elif interrupted:
        reason = "interrupted"
    elif failed is not None:
        reason = f"{failed.name} failed before the start"
    else:
        reason = "no result"
    recording_lost = sup is not None and ("recorder" in sup.lost or (
        not interrupted and last_cut(sup)))
    if sup is not None and sup.cut:
        unsound = check_recordings(sup.cut, err)
        recording_lost = recording_lost or bool(unsound)
    if recording_lost and result is not None:
        result = result.model_copy(update={"faults": [*result.faults, FaultRecord(
            module="recorder", sim_time=result.sim_time, kind="recording")]})
    summary = build_summary(config, result, {ch.module: ch.pid for ch in children if ch.module},
                            wall, str(recording))
    summary["recordings"] = [str(p) for p in recording_files(run_dir)]
    summary["recording_missing"] = missing_steps(sup, run_dir, result)
    summary["cpu"] = cpu_use(sup.instances if sup is not None else children,
                             result.steps if result else 0,
                             result.loop_wall_time if result else None,
                             cpu_marks.get("launcher"), forks_cpu)
    if sup is not None:
        summary["restarts"] = dict(sup.restarts)
    write_json(run_dir / "summary.json", summary)
    code = 0 if summary["ok"] and not recording_lost else (130 if interrupted else 1)
    if failed is not None and not interrupted:
        code = 2 if failed.popen.returncode == 2 else 1
    run_info["finished"] = {
        "exit_code": code, "reason": reason,
        "order": result.order if result else None,
        "dropped": result.dropped if result else None,
        "launcher_dropped": dict(progress.drops.kinds),
        "loop_wall_time": result.loop_wall_time if result else None,
        "error": result.error if result else None,
        "exit_codes": {ch.name: ch.popen.returncode for ch in children},
    }
    write_json(run_dir / "run.json", run_info)
    if as_json:
        import json

        sys.stdout.write(json.dumps(summary, indent=2) + "\n")
    else:
        print_summary(summary, reason)
    if result is not None and result.error:
        err.print(f"artpark-swarm up: {result.error}", markup=False)
    elif failed is not None and not interrupted:
        err.print(failure_line(failed), markup=False, soft_wrap=True)
    elif interrupted:
        err.print("artpark-swarm up: interrupted", markup=False)
    elif result is None:
        coordinator = children[0] if children else None
        where = f"; see {coordinator.log_path}" if coordinator else ""
        err.print(f"artpark-swarm up: the coordinator ended without a result{where}",
                  markup=False)
    return code


def respec(run_dir: Path) -> Any:
    """How the supervisor starts a lost child again: a coordinator resumes the run, a recorder
    continues the recording in the next file, a module asks for its own state by itself."""
    def spec_of(ch: Child) -> Launch:
        assert ch.spec is not None
        if isinstance(ch.spec, CoordinatorLaunch):
            return ch.spec.model_copy(update={"resume": True, "wait_for_launcher": False})
        if isinstance(ch.spec, RecorderLaunch):
            return ch.spec.model_copy(update={"rrd": next_recording(run_dir), "resume": True})
        return ch.spec
    return spec_of


def missing_steps(sup: Supervisor | None, run_dir: Path, result: RunResult | None
                  ) -> list[list[int]]:
    """The steps of the run that no recording file holds, as inclusive ranges — read back from
    the files (:func:`~artpark_swarm.recordings.recorded_steps`, about a second for a 16-module
    run's) when a recorder was lost, cut or restarted; else none (one recorder that lived
    through the run took every Tick: the clock waited for it)."""
    if sup is None or result is None or not (
            sup.cut or "recorder" in sup.lost or "recorder" in sup.restarts):
        return []
    present, _ = recorded_steps(recording_files(run_dir))
    return missing_ranges(present, result.steps)


def check_recordings(cut: list[Path], err: Any) -> list[Path]:
    """Repair the recording files whose recorder was killed (no footer); the ones that still
    do not verify, each said on one line."""
    bad = []
    for path in cut:
        if not path.exists():
            continue
        if not repair(path):
            why = verify(path) or "does not verify"
            err.print(f"artpark-swarm up: recording {path}: {why}", markup=False,
                      soft_wrap=True)
            bad.append(path)
    return bad


def from_ledger(progress: Progress, reason: str, error: str) -> RunResult:
    """A result from what the launcher last heard (the latest chain message: plan, docks,
    faults, losses), when no coordinator is left to say how the run ended."""
    c = progress.last_chain
    lost = [COORDINATOR] if reason == "coordinator lost" else []
    if c is None:
        return RunResult(assembled=False, reason=reason, error=error, steps=progress.step + 1,
                         sim_time=progress.sim_time)
    chain = [c.head, *(f for f, _ in c.links)] if c.head else []
    return RunResult(assembled=False, reason=reason, error=error, chain=chain, order=c.order,
                     steps=progress.step + 1, sim_time=progress.sim_time, docks=c.docks,
                     faults=[*c.faults, *(FaultRecord(module=m, sim_time=progress.sim_time,
                                                      kind="lost") for m in lost)],
                     collisions=c.collisions, lost=c.lost, replans=c.replans,
                     resumes=c.resumes)


def own_cpu() -> float:
    """CPU seconds (user + system, all threads) this launcher has used so far."""
    import resource

    me = resource.getrusage(resource.RUSAGE_SELF)
    return me.ru_utime + me.ru_stime


def cpu_use(children: list[Child], steps: int, loop_wall_time: float | None,
            launcher_start: float | None, forks_cpu: float | None = None) -> dict[str, Any]:
    """Where the run's CPU went (user + system seconds, all threads): ``start_up``, used by each
    role until the run got under way, and ``stepping``, used after — the coordinator, the
    recorder, the modules (every instance, restarts included: a restart's start-up counts as
    stepping) and this launcher — with their totals and the stepping's ms per step (all
    processes, and the modules'). The fork server's (``forks_cpu``: the imports every child
    shares) counts as the launcher's start-up. ``unknown``: processes whose use is not known
    (not reaped here); ``stepping_wall``: the coordinator's wall seconds from the first step to
    the last."""
    start = dict.fromkeys(CPU_ROLES, 0.0)
    after = dict.fromkeys(CPU_ROLES, 0.0)
    unknown = []
    for ch in children:
        role = "modules" if ch.role == "module" else ch.role
        if ch.cpu is None:
            unknown.append(ch.name)
            continue
        first = min(ch.cpu_start or 0.0, ch.cpu)
        start[role] += first
        after[role] += ch.cpu - first
    now = own_cpu()
    start["launcher"] = min(launcher_start or 0.0, now)
    after["launcher"] = now - start["launcher"]
    start["launcher"] += forks_cpu or 0.0

    def per_step(seconds: float) -> float | None:
        return round(1000 * seconds / steps, 3) if steps else None

    return {"start_up": {k: round(v, 3) for k, v in start.items()},
            "stepping": {k: round(v, 3) for k, v in after.items()},
            "start_up_total": round(sum(start.values()), 3),
            "stepping_total": round(sum(after.values()), 3),
            "stepping_ms_per_step": per_step(sum(after.values())),
            "modules_ms_per_step": per_step(after["modules"]),
            "stepping_wall": loop_wall_time, "unknown": unknown}


def watch(coord: Child, listener: Listener | None, progress: Progress, stop: StopFlag,
          err: Any, children: list[Child] | None = None, sup: Supervisor | None = None,
          run_info: dict[str, Any] | None = None,
          cpu_marks: dict[str, float] | None = None) -> Child | None:
    """Follow the run until the coordinator exits (and is not restarted) or a signal comes, or
    one of ``children`` fails before the run is under way (that child is returned). With
    ``sup``, children that end while the run goes are restarted by its policy
    (``run_info``'s processes kept up to date in ``run.json``). Once the run is under way,
    each child's CPU so far is its start-up (:attr:`Child.cpu_start`), and ``cpu_marks``
    gets the launcher's (``launcher``)."""
    live = None
    if err.is_terminal:
        from rich.live import Live

        live = Live(progress.table(), console=err, refresh_per_second=4, transient=False)
        live.start()
    try:
        next_draw = 0.0
        done_at: float | None = None
        """[monotonic s] when the coordinator's done came"""
        run_dir = Path(run_info["run_dir"]) if run_info else None
        spec_of = respec(run_dir) if run_dir is not None else (lambda ch: ch.spec)
        while True:
            lines = listener.drain(progress) if listener is not None else []
            if progress.started and cpu_marks is not None and "launcher" not in cpu_marks:
                cpu_marks["launcher"] = own_cpu()
                for ch in children or [coord]:
                    ch.cpu_start = ch.cpu_now()
            if sup is not None:
                for m in progress.take_stalled():
                    sup.kill(m)
                lost = listener.hub_lost_at if listener is not None else None
                if (lost is not None and progress.done is None and lost > coord.started
                        and time.time() - lost > HUNG_HUB and coord.alive()):
                    sup.kill("coordinator", "hung (its hub stopped answering)")
                if (progress.started and progress.done is None and coord.alive()
                        and coord.still_for() > HUNG_STILL):
                    sup.kill("coordinator", f"hung (it did not run for {HUNG_STILL:g} s)")
                if progress.done is not None and done_at is None:
                    done_at = time.monotonic()
                if done_at is not None and time.monotonic() - done_at > DONE_EXIT:
                    sup.kill("coordinator", f"still there {DONE_EXIT:g} s after done")
                if progress.started and sup.poll(progress.done is not None or bool(stop),
                                                 spec_of) and run_info is not None:
                    run_info["processes"] = sup.records()
                    write_json(Path(run_info["run_dir"]) / "run.json", run_info)
                lines += [f"[launcher] {n}" for n in sup.notes]
                for n in sup.notes:
                    progress.lines = (progress.lines + [f"[launcher] {n}"])[-EVENT_LINES:]
                sup.notes.clear()
                coord = sup.current("coordinator") or coord
                running = coord.alive() or sup.restarting("coordinator")
            else:
                running = coord.alive()
            if live is None:
                for line in lines:
                    err.print(line, highlight=False, markup=False, soft_wrap=True)
            now = time.monotonic()
            if live is not None and now > next_draw:
                live.update(progress.table())
                next_draw = now + 0.25
            failed = failed_before_start(children or [coord], progress)
            if failed is not None and not stop:
                return failed
            if not running or stop:
                break  # drained once more after the coordinator ended: its done is in
            if not lines:
                time.sleep(0.02)
    finally:
        if live is not None:
            live.update(progress.table())
            live.stop()
    return None


def open_listener(config: SwarmConfig, credentials: Path, coordinator: Child, stop: StopFlag,
                  telemetry: bool = True) -> Listener | None:
    """The launcher's :class:`Listener`, tried in rounds of :data:`LISTEN_ATTEMPT` while the
    coordinator runs, for up to ``sim.join_timeout`` (a hub may take seconds to come up on a
    loaded machine; the coordinator waits for the launcher as long): None at once when the
    coordinator has exited (it could not open the hub) or a signal came; the last error at the
    deadline."""
    zcfg = config.zenoh
    quick = config.model_copy(update={"zenoh": zcfg.model_copy(
        update={"connect_timeout": min(LISTEN_ATTEMPT, zcfg.connect_timeout)})})
    deadline = time.monotonic() + max(zcfg.connect_timeout, config.sim.join_timeout)
    while True:
        try:
            return Listener(quick, credentials, telemetry)
        except Exception:
            if not coordinator.alive() or stop:
                return None
            if time.monotonic() > deadline:
                raise


def last_cut(sup: Supervisor) -> bool:
    """Whether the run's last recorder ended cut (killed, or an error exit: its file has no
    footer) with no recorder after it to continue the recording: one lost once the run was
    over, whose unwritten tail is gone."""
    last = sup.current("recorder")
    return (last is not None and isinstance(last.spec, RecorderLaunch)
            and last.spec.rrd in sup.cut)


def failed_before_start(children: list[Child], progress: Progress) -> Child | None:
    """A child that exited with an error while the run was not yet under way: a member the
    coordinator never announced as joined, or announced as gone (it would wait for it until
    ``sim.join_timeout``), or the coordinator itself before it announced anyone (it could not
    open the hub, or read its config). None once the run is under way (the coordinator then
    reports a member that leaves) or over."""
    if progress.started or progress.done is not None:
        return None
    for ch in children:
        code = None if ch.alive() else ch.popen.returncode
        if code is None or code == 0:
            continue
        if ch.role == "coordinator":
            if not progress.joined - {COORDINATOR}:
                return ch
        elif (ch.module or ch.role) not in progress.joined or (
                ch.module or ch.role) in progress.left:
            return ch
    return None


def failure_line(child: Child) -> str:
    """One line: which child failed, how, and the last line of its log."""
    code = child.popen.returncode
    how = f"was killed by signal {-code}" if code is not None and code < 0 else (
        f"exited with code {code}")
    last = last_log_line(child)
    return (f"artpark-swarm up: {child.name} {how} before the run started"
            + (f": {last}" if last else f"; see {child.log_path}"))
