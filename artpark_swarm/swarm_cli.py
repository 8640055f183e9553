"""The swarm commands: ``up``, ``module``, ``validate``, ``schema``.

``up CONFIG [--out DIR] [--json] [--realtime F] [--seed N] [--spawn | --connect URL]``
    run a whole swarm (:mod:`artpark_swarm.up`); exit 0 assembled, 1 not, 2 bad input.
``module CONFIG --id ID [--connect tcp/HOST:PORT] [--seed N]``
    run one module process that joins a running swarm (e.g. from another host): the same
    :func:`modules.process.main` that ``up`` starts, with the flags given here.
``validate CONFIG``
    check a config: ``OK`` and a one-line summary (exit 0), or the one-line error (exit 2).
``schema``
    the JSON Schema of config files on stdout.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from artpark_protocol.errors import UserError
from artpark_swarm import flags

if TYPE_CHECKING:
    from artpark_protocol.config import SwarmConfig


def configure(name: str, parser: argparse.ArgumentParser) -> None:
    if name == "schema":
        return
    flags.add(parser, "config")
    if name == "up":
        flags.add(parser, "out", help="run folder (default: runs/<swarm>-<timestamp>)")
        flags.add(parser, "json", help="print only the summary JSON on stdout")
        flags.add(parser, "realtime")
        flags.add(parser, "seed")
        g = parser.add_mutually_exclusive_group()
        flags.add(g, "spawn")
        flags.add(g, "viewer_url")
    elif name == "module":
        flags.add(parser, "module_id")
        flags.add(parser, "hub")
        flags.add(parser, "credentials")
        flags.add(parser, "seed")


def check_zenoh_file(config: SwarmConfig, config_path: Path) -> None:
    """UserError unless zenoh takes the config's native ``zenoh.json5`` file, for the hub and
    for its members (read only: nothing is opened)."""
    import zenoh

    from artpark_protocol.transport import zenoh_config

    for hub in (True, False):
        try:
            zenoh_config(config.zenoh, hub=hub)
        except zenoh.ZError as exc:
            text = " ".join(str(exc).split()).split(" at /")[0]
            raise UserError(f"{config_path}: zenoh.json5: {text}") from None


def drive_limits(config: SwarmConfig) -> list[str]:
    """For each drive phase: the sharpest curvature it asks for, and the largest the chain can
    follow without slip at its joint limit (:func:`artpark_core.chain_model.max_curvature`)."""
    from artpark_core.chain_model import max_curvature

    robots = [config.robot_for(m) for m in config.module_ids]
    limits = [r.limits.phi_max for r in robots if r.limits.phi_max is not None]
    out = []
    for j, phase in enumerate(config.scenario or []):
        if phase.kind != "drive":
            continue
        sharpest = max(abs(k) for k in phase.spec.curvatures())  # type: ignore[union-attr]
        most = (f"{max_curvature(min(limits), robots):.3g} 1/m at its "
                f"{math.degrees(min(limits)):g} deg joint limit" if limits else "any curvature "
                "(no joint limit)")
        out.append(f"scenario.{j}.drive: sharpest curvature {sharpest:g} 1/m; the "
                   f"{len(robots)}-module chain can follow {most}")
    return out


def run(args: argparse.Namespace) -> int:
    from artpark_protocol.config import config_schema, load_config

    if args.command == "schema":
        sys.stdout.write(json.dumps(config_schema(), indent=2) + "\n")
        return 0
    config = load_config(args.config)
    if config.zenoh.json5 is not None:
        check_zenoh_file(config, args.config)
    if args.command == "validate":
        sys.stdout.write(f"OK {args.config}: {config.summary_line()}\n")
        for line in drive_limits(config):
            sys.stdout.write(f"  {line}\n")
        return 0
    if args.command == "module":
        from artpark_protocol.runtime import setup_logging
        from modules.process import main as module_main

        config = config.with_overrides(seed=args.seed)
        if args.credentials is not None:
            config = config.model_copy(update={"zenoh": config.zenoh.model_copy(
                update={"credentials": args.credentials})})
        return module_main(config, args.module_id, connect=args.hub,
                           log=setup_logging(args.module_id))
    if args.command == "up":
        from artpark_swarm.up import run_up

        config = config.with_overrides(seed=args.seed, realtime=args.realtime)
        if args.viewer_url is not None:
            from recorder.viewer import check_url

            try:
                check_url(args.viewer_url)
            except ValueError as exc:
                raise UserError(str(exc)) from None
        return run_up(config, args.config, out=args.out, as_json=args.json, spawn=args.spawn,
                      viewer_url=args.viewer_url)
    raise UserError(f"unknown command {args.command!r}")
