"""The run's summary (``summary.json`` and the table ``up`` prints), from the coordinator's
``done`` event alone: its :class:`~artpark_protocol.messages.RunResult`, plus what only the
launcher knows (the pids, the wall time, where the recording is)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pydantic import ValidationError

from artpark_protocol.config import SwarmConfig
from artpark_protocol.messages import Event, RunResult

CPU_ROLES = ("modules", "coordinator", "recorder", "launcher")
"""The roles whose CPU the summary's ``cpu`` counts (every module's together)."""

NO_MODULE_RESULT: dict[str, Any] = {"final": None, "docked_to": None, "dock_time": None,
                                    "front_coupler": None, "rear_coupler": None}
"""A module's entry when the coordinator never said how the run ended."""


def result_of(done: Event | None) -> RunResult | None:
    """The result a ``done`` event carries; None when there is none or it does not validate."""
    if done is None:
        return None
    try:
        return RunResult.model_validate(done.data)
    except ValidationError:
        return None


def build_summary(config: SwarmConfig, result: RunResult | None, pids: dict[str, int],
                  wall_time: float, recording: str) -> dict[str, Any]:
    """``summary.json``: the result's fields (empty ones without a result), every configured
    module with its pid, the wall time and the recording's path. ``ok``: every phase of the
    scenario did what it set out to (one assemble phase without ``scenario:``), each in
    ``phases`` (kind, start, end, ok, docks, collisions, reason); ``assembled``: ok, and every
    module still alive is in one chain at the end; ``full_chain``: assembled, and none was lost
    (``lost``, the modules planned around; ``replans``, each new plan); ``clean``: ok and no
    collision on the way; ``dock_position_error_median``/``_p95`` over the run's docks [m]."""
    r = result or RunResult(assembled=False, reason="no result")
    data = r.model_dump(mode="json")
    modules = {m: {"pid": pids.get(m), **(data["modules"].get(m) or NO_MODULE_RESULT)}
               for m in config.module_ids}
    return {
        "ok": r.ok,
        "assembled": r.assembled,
        "chain": data["chain"],
        "steps": r.steps,
        "sim_time": r.sim_time,
        "wall_time": wall_time,
        "modules": modules,
        "docks": data["docks"],
        **dock_error_stats([d.position_error for d in r.docks]),
        "faults": data["faults"],
        "collisions": data["collisions"],
        "lost": data["lost"],
        "full_chain": r.assembled and not r.lost,
        "replans": data["replans"],
        "resumes": data["resumes"],
        "clean": r.ok and not r.collisions,
        "phases": data["phases"],
        "recording": recording,
    }


def dock_error_stats(errors: list[float]) -> dict[str, float | None]:
    """Median and p95 (linear interpolation) of the docks' position errors [m]; None without
    a dock."""
    if not errors:
        return {"dock_position_error_median": None, "dock_position_error_p95": None}
    e = np.asarray(errors, dtype=float)
    return {"dock_position_error_median": float(np.percentile(e, 50)),
            "dock_position_error_p95": float(np.percentile(e, 95))}


def _fmt(value: float | None, fmt: str, scale: float = 1.0) -> str:
    return "-" if value is None or not math.isfinite(value) else format(value * scale, fmt)


def print_summary(summary: dict[str, Any], reason: str) -> None:
    """The summary as a table on stdout; text from the run is printed literally."""
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    con = Console()
    title = "ASSEMBLED" if summary["assembled"] else (
        "SCENARIO DONE" if summary.get("ok") else "NOT assembled")
    t = Table(title=Text(f"{title}: "
                         f"{' <- '.join(summary['chain']) or '-'}"))
    for col in ("module", "pid", "docked to", "dock time [s]", "x [m]", "y [m]", "psi [deg]",
                "phi [deg]"):
        t.add_column(Text(col))
    deg = 180.0 / math.pi
    for m, r in summary["modules"].items():
        f = r["final"] or {}
        t.add_row(Text(m), str(r["pid"]), Text(r["docked_to"] or "-"),
                  _fmt(r["dock_time"], ".2f"), _fmt(f.get("x"), ".3f"), _fmt(f.get("y"), ".3f"),
                  _fmt(f.get("psi"), ".2f", deg), _fmt(f.get("phi"), ".2f", deg))
    con.print(t)
    out = []
    for d in summary["docks"]:
        out.append(f"  dock {d['follower']} -> {d['leader']}: {d['position_error'] * 1000:.2f} mm, "
                   f"{d['heading_error_deg']:.2f} deg at {d['sim_time']:.2f} s")
    if summary.get("dock_position_error_median") is not None:
        out.append(f"  dock position error: median "
                   f"{summary['dock_position_error_median'] * 1000:.2f} mm, p95 "
                   f"{summary['dock_position_error_p95'] * 1000:.2f} mm")
    phases = summary.get("phases") or []
    for p in phases if len(phases) > 1 else []:  # (one assemble phase: the table says it)
        verdict = "ok" if p["ok"] else "FAILED" if p["ok"] is False else "not over"
        span = f"{p['start']:.2f}-{p['end']:.2f} s" if p["end"] is not None else (
            f"from {p['start']:.2f} s")
        out.append(f"  phase {p['index'] + 1} {p['kind']}: {verdict}, {span}, {p['docks']} docks, "
                   f"{p['collisions']} collisions: {p['reason']}")
    for fl in summary["faults"]:
        out.append(f"  fault: {fl['module']} {fl['kind']} at {fl['sim_time']:.2f} s")
    for c in summary.get("collisions", []):
        out.append(f"  collision {c['a']} / {c['b']}: {c['depth'] * 1000:.1f} mm deep at "
                   f"({c['where'][0]:.3f}, {c['where'][1]:.3f}) at {c['sim_time']:.2f} s")
    for a, b in summary.get("recording_missing", []):
        what = f"step {a} is" if a == b else f"steps {a}-{b} are"
        out.append(f"  recording: {what} in no file (what a lost recorder had not written)")
    out.append(f"  {summary['steps']} steps, sim {summary['sim_time']:.2f} s, wall "
               f"{summary['wall_time']:.2f} s ({reason}); recording {summary['recording']}")
    cpu = summary.get("cpu")
    if cpu and cpu.get("stepping_ms_per_step") is not None:
        st, up = cpu["stepping"], cpu["start_up"]
        wall = cpu.get("stepping_wall")
        out.append(f"  CPU: start-up {cpu['start_up_total']:.1f} s (modules "
                   f"{up['modules']:.1f} s); stepping {cpu['stepping_total']:.1f} s"
                   + (f" in {wall:.1f} s of wall" if wall else "")
                   + f", {cpu['stepping_ms_per_step']:.1f} ms a step: modules "
                   f"{st['modules']:.1f} s, coordinator {st['coordinator']:.1f} s, recorder "
                   f"{st['recorder']:.1f} s, launcher {st['launcher']:.1f} s"
                   + (f" (not counted: {', '.join(cpu['unknown'])})" if cpu.get("unknown")
                      else ""))
    for line in out:
        con.print(line, soft_wrap=True, highlight=False, markup=False)
