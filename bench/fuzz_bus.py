"""Fuzz bench: garbage and well-formed hostile messages on a live swarm, from every role.

    python bench/fuzz_bus.py [--config configs/3mod.yaml] [--garbage 10000] [--hostile 1000]
                             [--seed 7] [--at-step N] [--live]
                             [--kill coordinator|recorder|module] [--json]

From a session with the credentials of each role in turn (every module, the recorder, the
launcher) it sends ``--garbage`` garbage and ``--hostile`` well-formed hostile messages to the
swarm's keys (see :mod:`artpark_swarm.fuzz`), and tries to connect without credentials. It
prints per process the messages it dropped and whether it crashed, per role what leaked where
the role may not publish, and whether the result equals an undisturbed run of the same config
and seed. ``--at-step N`` starts the attack once the clock has passed step N (for
``configs/drive.yaml``, say, in the chain's drive, when followers take their leaders' motion).
``--live``: hostile messages may carry the live step too — from a module's credentials on its own
keys that is a faulty module, so the result may change; nothing may crash, and the bench then
passes on no crash and nothing left running. ``--kill KIND``: that process (the coordinator —
the hub —, the recorder, or the config's middle module) is SIGKILLed halfway through the middle
role's flood, which goes on until ``up`` has restarted it and the run has stepped on (the
coordinator gathers the modules' status and resumes the run, the recorder its recording, the
module asks for its last state); the result must still be the undisturbed run's but for the
killed process's own fault record — and, for a module, its docks and the steps (it restarts
without its estimator's memory): the same chain. Loopback only; every process it starts is
stopped.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from artpark_protocol.config import load_config  # noqa: E402
from artpark_swarm.fuzz import (  # noqa: E402
    KILLABLE,
    RESUMED_STEPS,
    clean_run,
    comparable,
    fuzz_run,
    left_running,
)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "3mod.yaml")
    ap.add_argument("--garbage", type=int, default=10_000)
    ap.add_argument("--hostile", type=int, default=1_000)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--at-step", type=int, default=0, help="attack once the clock passed it")
    ap.add_argument("--live", action="store_true",
                    help="hostile messages at the live step too (a faulty member)")
    ap.add_argument("--kill", choices=KILLABLE, default=None,
                    help="kill this process mid-attack (up restarts it)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    config = load_config(args.config)
    with tempfile.TemporaryDirectory(prefix="fuzz-") as tmp:
        t = Path(tmp)
        clean = clean_run(args.config, t / "clean")
        rep = fuzz_run(config, args.config, t / "fuzz", n_garbage=args.garbage,
                       n_hostile=args.hostile, seed=args.seed, at_step=args.at_step,
                       live=args.live, kill=args.kill)
        same = (comparable(rep["summary"], rep["killed"])
                == comparable(clean, rep["killed"]))
        alive = left_running(t / "fuzz")
    out = {
        "config": str(args.config), "garbage_per_role": args.garbage,
        "hostile_per_role": args.hostile, "at_step": args.at_step, "live": args.live,
        "exit_code": rep["exit_code"],
        "same_result_as_undisturbed": same, "left_running": alive,
        "processes": rep["processes"],
        "roles": [{"role": r.role, "connected": r.connected, "sent": r.sent, "leaked": r.leaked}
                  for r in rep["roles"]],
        "crashes": sum(p["crashed"] for p in rep["processes"].values()),
        "killed": rep["killed"], "restarts": rep["restarts"],
        "phases": [{"kind": ph.get("kind"), "ok": ph.get("ok"),
                    "max_gap": (ph.get("drive") or {}).get("max_gap")}
                   for ph in rep["summary"].get("phases") or []],
        "wall_time": round(rep["wall_time"], 1),
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"fuzz bench: {args.config}, {args.garbage} garbage + {args.hostile} hostile messages "
          f"per role, seed {args.seed}; wall {out['wall_time']} s\n")
    print("| process | exit code | crashed | dropped (logged count) |")
    print("|---|---:|---|---:|")
    for name, p in out["processes"].items():
        print(f"| {name} | {p['exit_code']} | {'YES' if p['crashed'] else 'no'} | "
              f"{p['dropped']} |")
    print("\n| role | connected | sent | leaked where it may not publish |")
    print("|---|---|---:|---:|")
    for r in out["roles"]:
        print(f"| {r['role']} | {'yes' if r['connected'] else 'refused'} | {r['sent']} | "
              f"{r['leaked']} |")
    if rep["killed"]:
        k = rep["killed"]
        back = (f"back, the run {RESUMED_STEPS} steps on, after {k['back_after']} s"
                if k["back_after"] is not None else "NOT back before the run ended")
        print(f"\n{k['name']} (pid {k['pid']}) killed at step {k['step']} mid-flood; {back}; "
              f"restarts in the run: {rep['restarts']}")
    for ph in out["phases"]:
        gap = (f", couplers at most {1e3 * ph['max_gap']:.3f} mm apart"
               if ph.get("max_gap") is not None else "")
        print(f"phase {ph['kind']}: {'ok' if ph['ok'] else 'FAILED'}{gap}")
    but = ("" if rep["killed"] is None else " (but for the kill's fault record" + (
        ", the module's docks and steps)" if rep["killed"]["kind"] == "module" else ")"))
    print(f"\ncrashes: {out['crashes']}; result equals the undisturbed run{but}: "
          f"{'yes' if same else 'NO'}; exit code {rep['exit_code']}; "
          f"left running: {alive or 'none'}")
    back = rep["killed"] is None or rep["killed"]["back_after"] is not None
    return 0 if ((same or args.live) and back and out["crashes"] == 0 and not alive) else 1


if __name__ == "__main__":
    raise SystemExit(main())
