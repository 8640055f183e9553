"""Small helpers shared by the swarm's processes: stop on signals, polling back-off, a watchdog
for a busy main thread, drop counting, logging, atomic JSON files.

Zenoh samples are received through channels polled with ``try_recv`` in each process's main
loop (never handled in a callback, DESIGN §5); :class:`Backoff` keeps that loop from burning a
core while idle and adds little latency when traffic flows. A loop that waits for samples on
known keys rings a :class:`Doorbell` from them and sleeps on it: it then wakes when a sample
comes, not on a timer.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import sys
import threading
import time
import traceback
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)


class StopFlag:
    """Set by SIGTERM / SIGINT / SIGHUP, polled by a main loop, which then closes cleanly.

    ``StopFlag.install()`` for a process's whole life; ``with StopFlag() as stop:`` for a
    stretch of it (the previous handlers come back on exit). ``stop.signum`` is the signal
    that set it; code may also set it itself (``stop.set(-1)``) to end the loop. A handler it
    replaces that says it has fired already (its ``fired`` attribute true — the command line's
    Ctrl-C handler, whose exception Python may have swallowed) sets it at once.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def __bool__(self) -> bool:
        return self.signum is not None

    def set(self, signum: int) -> None:
        self.signum = signum

    def _handler(self, signum: int, _frame: FrameType | None) -> None:
        self.signum = signum

    def __enter__(self) -> StopFlag:
        for sig in STOP_SIGNALS:
            self._old[sig] = old = signal.signal(sig, self._handler)
            if getattr(old, "fired", False) and self.signum is None:
                self.signum = sig
        return self

    def __exit__(self, *_exc: object) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)
        self._old.clear()

    @classmethod
    def install(cls) -> StopFlag:
        return cls().__enter__()


class Doorbell:
    """Rung by a zenoh callback subscriber on the keys a loop waits for; the loop sleeps on it.

    ``session.declare_subscriber(key, bell.ring)`` beside the loop's channel subscriber on the
    same key: the callback only sets a :class:`threading.Event` (no zenoh call, nothing that
    blocks, DESIGN §5). The samples themselves are still taken from the channel. A ring may come
    a moment before its sample is in the channel: :class:`Backoff` polls twice more before it
    sleeps on the bell again.
    """

    def __init__(self) -> None:
        self._event = threading.Event()

    def ring(self, _sample: object = None) -> None:
        self._event.set()

    def wait(self, timeout: float) -> bool:
        """Sleep until rung or ``timeout`` [s] → whether it was rung (and unring it)."""
        rung = self._event.wait(timeout)
        self._event.clear()
        return rung


class Backoff:
    """Sleep a little longer each idle poll: a few bare yields, then 20 µs doubling to ``cap``.

    With a ``bell`` (:class:`Doorbell`): sleep on the bell (at most ``idle`` s, so that what no
    bell rings for — signals, queries, liveliness — is still seen) — but after a ring (and
    when new) first one yield and one 50 µs nap, for a sample a moment behind its ring.
    :meth:`reset` (the loop found work) goes straight to the bell next: the next message is a
    step away, and polling for it would only take the CPU from the processes computing it."""

    def __init__(self, cap: float = 0.002, bell: Doorbell | None = None,
                 idle: float = 0.02) -> None:
        self.cap = cap
        self.bell = bell
        self.idle = idle
        self._n = 0
        self._rung = True

    def reset(self) -> None:
        self._n = 0
        self._rung = False

    def wait(self) -> None:
        self._n += 1
        if self.bell is not None:
            if self._rung and self._n == 1:
                time.sleep(0)
            elif self._rung and self._n == 2:
                time.sleep(50e-6)
            else:
                self._rung = self.bell.wait(self.idle)
                self._n = 0
        elif self._n <= 3:
            time.sleep(0)
        else:
            time.sleep(min(self.cap, 20e-6 * 2 ** min(self._n - 4, 16)))


EXIT_BUSY = 3
"""The exit code of a process that ended itself because its main thread was busy without
making progress (:class:`Watchdog`): a failure, which a restart may mend."""


class Watchdog:
    """Ends a process whose main thread is busy in an endless loop.

    A daemon thread reads ``progress()`` (any value that changes each time the main loop comes
    round, e.g. a counter it increments) every ``timeout`` / 5 wall seconds. When it has not
    changed for ``timeout`` seconds although the watched thread used at least ``busy`` ·
    ``timeout`` seconds of CPU meanwhile, :meth:`check` gives the watched thread's stack and
    the thread calls ``on_stuck(stack)`` once — which, in a process, logs it and ends the
    process (``os._exit(EXIT_BUSY)``). A thread that waits (a sleep, a blocking call, a deadlock)
    uses no CPU and is not taken for stuck: that is another rule's job. Nor is one that comes
    round however busy. The watched thread: ``thread`` (a :attr:`threading.Thread.ident`), by
    default the main thread. A loop that holds the GIL in C code all the while (one huge numpy
    call) keeps this thread from running at all, and is not caught.
    """

    def __init__(self, progress: Callable[[], object], timeout: float,
                 on_stuck: Callable[[str], None], *, busy: float = 0.5,
                 thread: int | None = None) -> None:
        self.progress = progress
        self.timeout = timeout
        self.busy = busy
        self.on_stuck = on_stuck
        self.ident = thread if thread is not None else threading.main_thread().ident
        self._clock = time.pthread_getcpuclockid(self.ident)
        self._last: tuple[object, float, float] = (progress(), time.monotonic(), self._cpu())
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _cpu(self) -> float:
        return time.clock_gettime(self._clock)

    def check(self) -> str | None:
        """Compare with the last check → the watched thread's stack when it is stuck, else
        None."""
        value, now, cpu = self.progress(), time.monotonic(), self._cpu()
        seen, since, cpu0 = self._last
        if value != seen:
            self._last = (value, now, cpu)
            return None
        if now - since < self.timeout or cpu - cpu0 < self.busy * self.timeout:
            return None
        frame = sys._current_frames().get(self.ident)  # noqa: SLF001 - the one way to see it
        stack = "".join(traceback.format_stack(frame)) if frame is not None else "(gone)\n"
        return (f"busy for {now - since:.1f} s ({cpu - cpu0:.1f} s of CPU) without coming "
                f"round; its stack:\n{stack}")

    def _run(self) -> None:
        while not self._stop.wait(self.timeout / 5):
            stuck = self.check()
            if stuck is not None:
                self.on_stuck(stuck)
                return

    def start(self) -> Watchdog:
        self._thread = threading.Thread(target=self._run, name="watchdog", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()

    def __enter__(self) -> Watchdog:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.stop()


def setup_logging(name: str, level: int = logging.INFO) -> logging.Logger:
    """Log lines ``time name level message`` to stderr (the launcher sends it to a log file)."""
    logging.basicConfig(
        stream=sys.stderr, level=level,
        format=f"%(asctime)s {name} %(levelname)s %(message)s",
    )
    return logging.getLogger(name)


class DropCounter:
    """Counts dropped messages by kind (one word: ``malformed``, ``unknown_id``, ...); logs the
    first drop of each kind only, so a flood of one kind costs one log line however long it
    lasts. ``log`` None: count only (the caller reports)."""

    def __init__(self, log: logging.Logger | None) -> None:
        self.log = log
        self.count = 0
        self.kinds: Counter[str] = Counter()

    def drop(self, key: str, reason: str, kind: str = "malformed") -> bool:
        """Record one drop; True when it is the first of its kind (then it is logged)."""
        self.count += 1
        self.kinds[kind] += 1
        first = self.kinds[kind] == 1
        if first and self.log is not None:
            self.log.warning("%s (further %s drops are counted, not logged)",
                             self.describe(key, reason, kind), kind)
        return first

    def reject(self, key: str, exc: ValueError) -> bool:
        """:meth:`drop` for the error that rejected a message (its kind when it has one)."""
        return self.drop(key, str(exc), getattr(exc, "kind", "malformed"))

    def describe(self, key: str, reason: str, kind: str) -> str:
        return f"dropped message #{self.count} on {key} [{kind}]: {reason}"

    def summary(self) -> str:
        """``N dropped (kind n, ...)``, most frequent kind first; ``0 dropped`` when none."""
        if not self.count:
            return "0 dropped"
        kinds = ", ".join(f"{k} {n}" for k, n in self.kinds.most_common())
        return f"{self.count} dropped ({kinds})"


def process_cpu(pid: int) -> float | None:
    """CPU seconds (user + system, all its threads) process ``pid`` has used so far, read from
    ``/proc/<pid>/stat``; None once it has ended (or where there is no ``/proc``)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def write_json(path: Path, data: Any) -> None:
    """Write JSON atomically (a reader never sees half a file)."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, path)
