"""A run's recording files: which there are, the next one, and making a broken one whole.

A run records into ``RUN/recording.rrd``; when its recorder is lost and started again, the new
one (``resume``, the same recording id) writes ``recording.1.rrd``, then ``recording.2.rrd``, …
— one Rerun recording in several files (``rerun RUN/recording*.rrd`` opens one timeline with a
gap). A recorder killed outright (SIGKILL) leaves its file without the footer Rerun's
``rrd verify`` asks for: :func:`repair` writes it again, whole, with the footer.

:func:`verify` and :func:`repair` run Rerun's own command-line tool (``rerun rrd verify``/
``merge``, the binary that comes with rerun-sdk) as a child process; :func:`recorded_steps` reads
the files with Rerun's reader (imported when called); :func:`missing_ranges` says which steps none
of them holds. Use :func:`repair` only on a file whose writer has exited.
"""

from __future__ import annotations

import os
import subprocess
import warnings
from collections.abc import Iterable
from pathlib import Path

from recorder.trajectories import RECORDING, instance_of, table_for
from recorder.viewer import rerun_executable

CLI_TIMEOUT = 300.0
"""Wall seconds one ``rerun rrd`` command may take (a 16-module run's file: well under 1 s)."""


def recording_files(run_dir: Path) -> list[Path]:
    """``recording.rrd``, ``recording.1.rrd``, … that exist in ``run_dir``, in order."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return []
    found = [p for p in run_dir.iterdir() if RECORDING.match(p.name) and p.is_file()]
    return sorted(found, key=lambda p: instance_of(p) or 0)


def next_recording(run_dir: Path) -> Path:
    """Where the next recorder of the run writes: ``recording.rrd`` when there is none yet,
    else ``recording.N.rrd`` with N one past the highest there."""
    files = recording_files(run_dir)
    if not files:
        return Path(run_dir) / "recording.rrd"
    return Path(run_dir) / f"recording.{(instance_of(files[-1]) or 0) + 1}.rrd"


def trajectory_files(run_dir: Path) -> list[Path]:
    """The trajectory tables beside :func:`recording_files` (those that exist), in order: one
    per recorder instance (rows of one step and module may appear in two of them)."""
    return [t for t in map(table_for, recording_files(run_dir)) if t.is_file()]


def _rrd(*args: str, timeout: float) -> subprocess.CompletedProcess[str]:
    # CI=1: the rerun CLI sends no usage analytics (network: loopback only)
    return subprocess.run([rerun_executable(), "rrd", *args], capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, "CI": "1"},
                          stdin=subprocess.DEVNULL)


def _reason(r: subprocess.CompletedProcess[str]) -> str:
    """The first line of the CLI's complaint that says what is wrong (not its log lines)."""
    lines = [line.strip() for line in (r.stderr + "\n" + r.stdout).splitlines() if line.strip()]
    lines = [line for line in lines if " INFO " not in line and "\x1b[" not in line] or lines
    for line in lines:
        if not line.startswith("Error: Verification failed"):
            return line
    return lines[0] if lines else f"rerun rrd exited with code {r.returncode}"


def verify(path: Path, *, timeout: float = CLI_TIMEOUT) -> str | None:
    """None when ``rerun rrd verify PATH`` passes (the file loads, footer included), else one
    line saying why not."""
    path = Path(path)
    if not path.is_file():
        return f"{path}: no such file"
    try:
        r = _rrd("verify", str(path), timeout=timeout)
    except subprocess.TimeoutExpired:
        return f"{path}: rerun rrd verify took longer than {timeout:g} s"
    return None if r.returncode == 0 else _reason(r)


def repair(path: Path, *, timeout: float = CLI_TIMEOUT) -> bool:
    """Make ``path`` verify again after its writer died: True when it does.

    A SIGKILLed writer leaves every chunk it wrote but no footer, maybe half a message at the
    end. ``rerun rrd merge --continue-on-error`` reads what can be read — every whole chunk of
    the recording and of its blueprint, the recording id and properties — and writes it again
    with a footer, into a temporary file beside ``path`` that replaces it (atomically) only
    once it verifies. A sound file comes out with the same contents. False, ``path``
    untouched, when nothing verifiable could be written (no such file, the CLI failed).

    Cost, measured on 2 busy cores: 0.1 s for a 3-module run of 300 steps (0.6 MB), 4–5 s for
    18 MB — nearly all of it the check of the result (``rrd verify`` decodes every chunk; the
    merge itself: 0.4 s). Nothing needs the old file while the run goes on: start the next
    recorder first, repair after."""
    path = Path(path)
    if not path.is_file():
        return False
    tmp = path.with_name(f".{path.stem}.repair.rrd")
    try:
        r = _rrd("merge", "--continue-on-error", "-o", str(tmp), str(path), timeout=timeout)
        if r.returncode != 0 or verify(tmp, timeout=timeout) is not None:
            return False
        os.replace(tmp, path)
        return True
    except subprocess.TimeoutExpired:
        return False
    finally:
        tmp.unlink(missing_ok=True)


def missing_ranges(present: Iterable[int], steps: int) -> list[list[int]]:
    """The steps 0 .. ``steps`` − 1 not in ``present``, as inclusive ranges ``[a, b]``."""
    have = set(present)
    out: list[list[int]] = []
    for k in range(steps):
        if k in have:
            continue
        if out and out[-1][1] == k - 1:
            out[-1][1] = k
        else:
            out.append([k, k])
    return out


def recorded_steps(paths: list[Path]) -> tuple[set[int], list[str]]:
    """Every value on the ``step`` timeline of these recordings (read back with Rerun's own
    reader), and the errors met (a recording cut short is read as far as it goes)."""
    from rerun.chunk import RrdReader

    present: set[int] = set()
    errors: list[str] = []
    for path in paths:
        try:
            with warnings.catch_warnings():  # "no footer": a recording cut short, read anyway
                warnings.simplefilter("ignore")
                chunks = list(RrdReader(path).stream())
            for chunk in chunks:
                if chunk.is_static or "step" not in chunk.timeline_names:
                    continue
                present.update(int(v) for v in chunk.to_record_batch().column("step").to_pylist()
                               if v is not None)
        except Exception as exc:  # noqa: BLE001 - rerun's reader raises its own kinds
            errors.append(f"{path.name}: {' '.join(str(exc).split())[:200]}")
    return present, errors
