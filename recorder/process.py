"""The recorder process: the only writer of Rerun (DESIGN §5).

Subscribes to ``artpark/<swarm>/**`` with a FIFO channel, decodes every sample by its key and
checks it for sense (:func:`artpark_protocol.checks.checked`; ticks only one step at a time,
nothing else more than one step past the last tick, :class:`TickClock`) — garbled, foreign or
senseless payloads are counted, logged once per kind and dropped — and hands it to
:meth:`recorder.rerun_log.RerunLog.on_message` in its main loop, never in a zenoh callback. Its
liveliness token ``alive/recorder`` is declared only once the subscriber and the recording are
ready, so the coordinator (which waits for it) starts no sooner. After the coordinator's
``done`` event it drains what is still in flight (until the bus is quiet) and closes;
SIGINT/SIGTERM close it too. Closing the RerunLog writes the .rrd footer.

Healing (the run goes on when a process is lost and ``up`` starts it again):

* **A SIGKILL loses little.** Every :data:`FLUSH_EVERY` wall seconds the queued scalars and
  drawings go out
  and Rerun's batcher is flushed, and the trajectory table is rewritten now and then
  (:data:`TABLE_EVERY`); a file left without its footer is made whole by
  ``artpark_swarm.recordings.repair``. At every tick it takes it says so on
  ``recorder/progress``, and the coordinator holds the clock while the recorder is more than
  ``supervision.recorder_lag`` steps behind: a killed recorder loses at most that many steps
  and what it took since its last flush, however loaded the machine.
* **A resumed recorder** (``resume=True``, in place of a lost one, writing ``recording.N.rrd``
  with the run's recording id) takes the first tick it hears at whatever step, then one step at
  a time, and marks the gap (``events/recorder``: "recorder resumed at step k"); what comes
  before that tick is dropped, but the coordinator's ``done`` (a recorder that replaced a hung
  one while the coordinator waited for the last Tick to be taken hears no tick). Its trails
  start from the earlier instances' trajectory tables.
* **A lost coordinator** (its liveliness token gone without ``done``): the recorder keeps
  recording and waits for it up to ``supervision.hub_timeout`` wall seconds ("coordinator lost
  at step k"); back in time ("coordinator back at step k"), the clock goes on, a repeat of a
  step already ticked is dropped; not back in time, the recorder closes its recording and
  exits with code 1.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from artpark_protocol.checks import Bounds, check_not_ahead, check_tick, checked
from artpark_protocol.config import SwarmConfig
from artpark_protocol.ids import COORDINATOR, RECORDER
from artpark_protocol.keys import KeySpace
from artpark_protocol.messages import Event, Header, Progress, Tick, encode
from artpark_protocol.runtime import Backoff, DropCounter, StopFlag
from artpark_protocol.transport import join_swarm
from recorder.trajectories import TrajectoryTable, earlier_tables, read_paths, table_for

if TYPE_CHECKING:
    from recorder.rerun_log import RerunLog

FIFO_CAPACITY = 1 << 16
QUIET = 0.3
"""After ``done``: stop once nothing arrived for this long [s] ..."""
DRAIN_MAX = 5.0
"""... or after this long at most [s]."""
FLUSH_EVERY = 0.25
"""Wall seconds between flushes of the recording (:meth:`RerunLog.flush`). Measured (3 modules,
100 steps/s, SIGKILL at a random moment): at most ~25 steps lost, where before the plots could
lose every step of the run (their columns went out every 256 values); files ~17 % larger (more,
smaller chunks). Every 1 s: ~90 steps lost, +4 %."""
TABLE_EVERY = 2.0
"""Wall seconds between rewrites of the trajectory table while the run goes, at least ..."""
TABLE_COST = 20.0
"""... and at least this many times as long as the last rewrite took (a big table costs at
most 1/20 of the recorder's time)."""


class TickClock:
    """The steps the recorder takes from the coordinator's ticks: the next one only
    (:func:`~artpark_protocol.checks.check_tick`), with two exceptions for a run that heals.

    A resumed recorder (``resume=True``) takes its first tick at whatever step. After the
    coordinator came back (:meth:`rejoin`), a tick at or before the last step is a repeat, not
    an error: :meth:`take` returns False for it until the next step comes.
    """

    def __init__(self, resume: bool = False) -> None:
        self.last = -1
        """The last step taken (−1: none yet)."""
        self.waiting = resume
        """A resumed recorder before its first tick."""
        self.rejoined = False
        """The coordinator came back and has not ticked a new step yet."""

    def take(self, step: int) -> bool:
        """True when ``step`` is the new step; False for a repeat after :meth:`rejoin`;
        :class:`~artpark_protocol.checks.Rejected` otherwise (stale, or more than one ahead)."""
        if self.waiting:
            self.waiting = False
        elif self.rejoined and step <= self.last:
            return False
        else:
            check_tick(step, self.last)
        self.rejoined = False
        self.last = step
        return True

    def rejoin(self) -> None:
        """The coordinator is back: it may tick the last step again before the next."""
        self.rejoined = True


def main(config: SwarmConfig, rrd_path: Path, *, spawn: bool = False,
         viewer_url: str | None = None, connect: list[str] | None = None,
         log: logging.Logger | None = None, recording_id: str | None = None,
         resume: bool = False) -> int:
    """Record the swarm into ``rrd_path`` until the coordinator is done; the exit code (1: the
    hub could not be reached, or the coordinator was lost for longer than
    ``supervision.hub_timeout``)."""
    import zenoh

    from recorder.rerun_log import RerunLog

    log = log or logging.getLogger(RECORDER)
    stop = StopFlag.install()
    keys = KeySpace(config.swarm)
    rlog = RerunLog(config, rrd_path, spawn=spawn, connect=viewer_url,
                    recording_id=recording_id, resume=resume)
    rec = _Recorder(config, rlog, log, resume)
    table = table_for(rrd_path)
    code = 0
    try:
        if resume:
            rlog.seed_trails(read_paths(earlier_tables(rrd_path)))
        session = join_swarm(config.zenoh, log, connect)
        if session is None:
            return 1
        with session as s:
            sub = s.declare_subscriber(keys.all, zenoh.handlers.FifoChannel(FIFO_CAPACITY))
            alive = s.liveliness().declare_subscriber(
                keys.alive(COORDINATOR), zenoh.handlers.FifoChannel(16), history=True)
            token = s.liveliness().declare_token(keys.alive(RECORDER))
            pub = s.declare_publisher(keys.progress)
            rec.progress = lambda step, t: pub.put(encode(Progress(
                swarm=config.swarm, module=RECORDER, step=step, sim_time=t)))
            log.info("recording swarm %s to %s (recording %s%s)", config.swarm, rrd_path,
                     rlog.recording_id, ", resumed" if resume else "")
            code = rec.run(sub, alive, stop, table)
            token.undeclare()
    finally:
        rlog.close()
        log.info("recorded %d messages, %s; %s closed", rec.count, rec.drops.summary(),
                 rrd_path)
        _write_trajectories(rec.paths, table, log)
    return code


class _Recorder:
    """The main loop's state: clock, coordinator, timers, counts."""

    def __init__(self, config: SwarmConfig, rlog: RerunLog, log: logging.Logger,
                 resume: bool) -> None:
        self.rlog = rlog
        self.log = log
        self.drops = DropCounter(log)
        self.bounds = Bounds.of(config)
        self.hub_timeout = config.supervision.hub_timeout
        self.clock = TickClock(resume)
        self.resume = resume
        self.paths = TrajectoryTable()
        self.count = 0
        self.repeats = 0
        self.sim_time = 0.0
        """The sim time of the last step taken."""
        self.coordinator_seen = False
        self.progress: Callable[[int, float], None] | None = None
        """Says how far the recording is (step, sim time): set once on the bus."""
        self.lost_at: float | None = None
        self.done_at: float | None = None

    def run(self, sub: Any, alive: Any, stop: StopFlag, table: Path) -> int:
        """Take samples until done (and drained), a signal, or the coordinator is lost for
        good (exit code 1)."""
        import zenoh

        last_msg = time.monotonic()
        next_flush = last_msg + FLUSH_EVERY
        next_table = last_msg + TABLE_EVERY
        table_version = 0
        backoff = Backoff(cap=0.005)
        while not stop:
            sample = sub.try_recv()
            now = time.monotonic()
            if now >= next_flush:
                self.rlog.flush()
                next_flush = now + FLUSH_EVERY
            if now >= next_table and self.paths.version != table_version:
                t0 = time.monotonic()
                _write_trajectories(self.paths, table, self.log, quiet=True)
                table_version = self.paths.version
                next_table = now + max(TABLE_EVERY, TABLE_COST * (time.monotonic() - t0))
            if sample is None:
                while (a := alive.try_recv()) is not None:
                    self.on_coordinator(a.kind == zenoh.SampleKind.PUT, now)
                if self.done_at is not None and (now - last_msg > QUIET
                                                 or now - self.done_at > DRAIN_MAX):
                    break
                if self.lost_at is not None and now - self.lost_at > self.hub_timeout:
                    self.give_up()
                    return 1
                backoff.wait()
                continue
            backoff.reset()
            last_msg = now
            self.take(str(sample.key_expr), sample.payload.to_bytes(), now)
        return 0

    def take(self, key: str, payload: bytes, now: float) -> None:
        """Check one sample and record it (or count why not)."""
        try:
            msg = checked(key, payload, self.bounds)
            if isinstance(msg, Tick):
                resumed = self.clock.waiting
                if not self.clock.take(msg.step):
                    self.repeats += 1
                    if self.repeats == 1:
                        self.log.info("tick %d repeated by the coordinator after its return "
                                      "(repeats are dropped)", msg.step)
                    return
                self.sim_time = msg.sim_time
                if self.progress is not None:  # how far it is: the clock waits for it
                    self.progress(msg.step, msg.sim_time)
                if resumed:
                    self.log.warning("recorder resumed at step %d", msg.step)
                    self.rlog.note(msg.step, msg.sim_time, f"recorder resumed at step "
                                   f"{msg.step} (the steps before are in the run's earlier "
                                   "recording files, but for what the lost recorder had not "
                                   "written: summary.json, recording_missing)")
            elif self.clock.waiting:
                # (done ends the run: it may come before any tick)
                if not (isinstance(msg, Event) and msg.ends_run):
                    self.drops.drop(key, "before the first tick a resumed recorder hears",
                                    kind="before_resume")
                    return
            else:
                check_not_ahead(msg, self.clock.last)
        except ValueError as exc:
            self.drops.reject(key, exc)
            return
        self.count += 1
        self.paths.add(msg)
        _log_message(self.rlog, msg, self.log)
        if isinstance(msg, Event) and msg.ends_run:
            self.done_at = now

    def on_coordinator(self, present: bool, now: float) -> None:
        """The coordinator's liveliness token appeared (``present``) or went."""
        step = max(self.clock.last, 0)
        if present:
            if self.lost_at is not None:
                self.log.warning("coordinator back at step %d after %.1f s", step,
                                 now - self.lost_at)
                self.rlog.note(step, self.sim_time, f"coordinator back at step {step} after "
                               f"{now - self.lost_at:.1f} s")
                self.clock.rejoin()
                self.lost_at = None
            self.coordinator_seen = True
        elif self.coordinator_seen and self.done_at is None and self.lost_at is None:
            self.lost_at = now
            self.log.warning("coordinator lost at step %d without 'done': recording on, waiting "
                             "up to %g s for it to come back", step, self.hub_timeout)
            self.rlog.note(step, self.sim_time, f"coordinator lost at step {step}: waiting up "
                           f"to {self.hub_timeout:g} s for it")

    def give_up(self) -> None:
        """The coordinator did not come back within ``hub_timeout``."""
        step = max(self.clock.last, 0)
        self.log.error("the coordinator did not come back within %g s (lost at step %d): "
                       "recording closed", self.hub_timeout, step)
        self.rlog.note(step, self.sim_time, f"coordinator not back after {self.hub_timeout:g} "
                       f"s: the recording ends at step {step}", error=True)


def _write_trajectories(paths: TrajectoryTable, path: Path, log: logging.Logger, *,
                        quiet: bool = False) -> None:
    """Write the table (``quiet``: a checkpoint while running, logged only on failure)."""
    try:
        paths.write(path)
        if not quiet:
            log.info("wrote %d trajectory rows to %s", len(paths), path)
    except Exception:  # noqa: BLE001 - the recording is safe; say why the table is missing
        log.exception("could not write %s", path)


def _log_message(rlog: RerunLog, msg: Header, log: logging.Logger) -> None:
    try:
        rlog.on_message(msg)
    except Exception:  # noqa: BLE001 - one bad drawing must not lose the recording
        log.exception("drawing failed on %s", type(msg).__name__)
