"""``artpark-swarm scatter``: write an explicit config from a random scatter.

``scatter --n N --area WxH [--min-separation D] [--seed S] [--base CONFIG] [--out FILE]``
draws the same modules a config's ``modules: {scatter: {n, area, min_separation, seed}}``
stands for (:class:`artpark_protocol.config.ScatterSettings`, validated the same way) and
writes a config with them as an explicit list: the base config's own settings (read as
written, its modules replaced), or without ``--base`` a minimal one (swarm ``scatterN``,
100 s of simulated time per module). The result is validated as any config before it is
written (to ``--out``, or stdout).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from artpark_protocol.errors import UserError
from artpark_swarm import flags
from artpark_swarm.argtypes import area_wxh

SECONDS_PER_MODULE = 100.0
"""sim.duration of a config written without --base, per module (one dock after another)."""
FLAG_OF = {"n": "--n", "area": "--area", "min_separation": "--min-separation",
           "seed": "--seed"}
"""Scatter fields and the flags that set them (an error names the flag)."""


def configure(name: str, parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--n", type=int, required=True, metavar="N",
                        help="number of modules (2 to 64)")
    parser.add_argument("--area", type=area_wxh, required=True, metavar="WxH",
                        help="width x height of the area the P points are drawn in [m], "
                             "centred at the origin, e.g. 9x8")
    parser.add_argument("--min-separation", type=float, default=1.0, metavar="D",
                        dest="min_separation",
                        help="least distance between two P points [m] (default 1.0)")
    flags.add(parser, "seed", default=0, help="seed of the scatter")
    parser.add_argument("--base", type=Path, metavar="CONFIG",
                        help="config whose settings the written one keeps (its modules are "
                             "replaced)")
    parser.add_argument("--out", type=Path, metavar="FILE",
                        help="write the config here (default: stdout)")


def scatter_section(args: argparse.Namespace) -> dict[str, Any]:
    return {"n": args.n, "area": list(args.area), "min_separation": args.min_separation,
            "seed": args.seed}


def base_data(base: Path | None, n: int) -> dict[str, Any]:
    """The settings of the written config, without modules (validated when ``base`` is given)."""
    if base is None:
        return {"swarm": f"scatter{n}",
                "sim": {"duration": SECONDS_PER_MODULE * n, "join_timeout": 120.0},
                "assembly": {"head": "auto", "order": "auto"}}
    import yaml

    from artpark_protocol.config import load_config, read_small_file

    load_config(base)  # one error line naming the file
    data = yaml.safe_load(read_small_file(base).decode("utf-8"))
    data.pop("modules", None)
    assembly = data.get("assembly")
    if isinstance(assembly, dict) and isinstance(assembly.get("order"), list):
        assembly["order"] = "auto"  # the modules it named are gone
    if isinstance(assembly, dict) and assembly.get("head", "auto") != "auto":
        assembly["head"] = "auto"
    return data


def render(data: dict[str, Any], modules: list[dict[str, Any]], header: str) -> str:
    """The config as YAML: the settings, then one flow-style line per module."""
    import yaml

    rest = {k: v for k, v in data.items() if k != "modules"}
    lines = [f"# {header}", yaml.safe_dump(rest, sort_keys=False).rstrip(), "modules:"]
    for m in modules:
        lines.append(f"  - {{id: {m['id']}, x: {m['x']}, y: {m['y']}, psi_deg: {m['psi_deg']}, "
                     f"phi_deg: {m['phi_deg']}}}")
    return "\n".join(lines) + "\n"


def build(args: argparse.Namespace) -> str:
    """The written config's text; a one-line UserError naming the flag at fault."""
    from pydantic import ValidationError

    from artpark_protocol.config import SwarmConfig, expand_scatter, first_error

    data = base_data(args.base, args.n)
    try:
        modules = expand_scatter({"scatter": scatter_section(args)}, data.get("robot"))
    except ValueError as exc:
        text = str(exc)
        prefix = "modules.scatter."
        if text.startswith(prefix):
            field, _, message = text[len(prefix):].partition(": ")
            flag = FLAG_OF.get(field.split(".")[0])
            if flag is not None:
                raise UserError(f"{flag}: {message}") from None
        raise UserError(text) from None
    try:
        SwarmConfig.model_validate({**data, "modules": modules})
    except ValidationError as exc:
        raise UserError(f"the written config: {first_error(exc)}") from None
    w, h = args.area
    header = (f"Drawn by: artpark-swarm scatter --n {args.n} --area {w:g}x{h:g} "
              f"--min-separation {args.min_separation:g} --seed {args.seed}"
              + (f" --base {args.base}" if args.base is not None else ""))
    return render(data, modules, header)


def run(args: argparse.Namespace) -> int:
    text = build(args)
    if args.out is None:
        sys.stdout.write(text)
        return 0
    try:
        args.out.write_text(text)
    except OSError as exc:
        raise UserError(f"--out {args.out}: {exc.strerror or exc}") from None
    sys.stderr.write(f"wrote {args.out}\n")
    return 0
