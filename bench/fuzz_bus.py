"""Fuzz bench: garbage and well-formed hostile messages on a live swarm, from every role.

    python bench/fuzz_bus.py [--config configs/3mod.yaml] [--garbage 10000] [--hostile 1000]
                             [--seed 7] [--at-step N] [--live] [--kill-coordinator] [--json]

From a session with the credentials of each role in turn (every module, the recorder, the
launcher) it sends ``--garbage`` garbage and ``--hostile`` well-formed hostile messages to the
swarm's keys (see :mod:`artpark_swarm.fuzz`), and tries to connect without credentials. It
prints per process the messages it dropped and whether it crashed, per role what leaked where
the role may not publish, and whether the result equals an undisturbed run of the same config
and seed. ``--at-step N`` starts the attack once the clock has passed step N (for
``configs/drive.yaml``, say, in the chain's drive, when followers take their leaders' motion).
``--live``: hostile messages may carry the live step too — from a module's credentials on its own
keys that is a faulty module, so the result may change; nothing may crash, and the bench then
passes on no crash and nothing left running. ``--kill-coordinator``: the coordinator (the hub)
is SIGKILLed before the middle role's flood; ``up`` restarts it, and the roles after it flood the
bus while the new coordinator gathers the modules' status and resumes the run (the result must
still equal the undisturbed run's). Loopback only; every process it starts is stopped.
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
    ap.add_argument("--kill-coordinator", action="store_true",
                    help="kill the coordinator mid-attack (up restarts it)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    config = load_config(args.config)
    with tempfile.TemporaryDirectory(prefix="fuzz-") as tmp:
        t = Path(tmp)
        clean = clean_run(args.config, t / "clean")
        rep = fuzz_run(config, args.config, t / "fuzz", n_garbage=args.garbage,
                       n_hostile=args.hostile, seed=args.seed, at_step=args.at_step,
                       live=args.live, kill_coordinator_mid=args.kill_coordinator)
        same = comparable(rep["summary"]) == comparable(clean)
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
        print(f"\ncoordinator (pid {k['pid']}) killed at step {k['step']} mid-flood; the new one "
              f"{RESUMED_STEPS} steps on after {k['resumed_after']} s; restarts in the run: "
              f"{rep['restarts']}")
    for ph in out["phases"]:
        gap = (f", couplers at most {1e3 * ph['max_gap']:.3f} mm apart"
               if ph.get("max_gap") is not None else "")
        print(f"phase {ph['kind']}: {'ok' if ph['ok'] else 'FAILED'}{gap}")
    print(f"\ncrashes: {out['crashes']}; result equals the undisturbed run: "
          f"{'yes' if same else 'NO'}; exit code {rep['exit_code']}; "
          f"left running: {alive or 'none'}")
    return 0 if ((same or args.live) and out["crashes"] == 0 and not alive) else 1


if __name__ == "__main__":
    raise SystemExit(main())
