"""argparse value types shared by the commands: each rejects bad input with a one-line message
(argparse turns it into ``error: argument --x: ...`` and exit code 2)."""

from __future__ import annotations

import argparse
import ast
import math
import operator
from collections.abc import Callable

from artpark_core.registry import Registry

_OPS = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.USub: operator.neg,
    ast.UAdd: operator.pos,
}


def parse_number(text: str) -> float:
    """A number or a small arithmetic expression in ``pi`` (``-pi/4``, ``3*pi/4``, ``0.5``)."""

    def ev(node: ast.AST) -> float:
        if isinstance(node, ast.Constant) and isinstance(node.value, int | float):
            return float(node.value)
        if isinstance(node, ast.Name) and node.id == "pi":
            return math.pi
        if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.left), ev(node.right))
        if isinstance(node, ast.UnaryOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.operand))
        raise ValueError(text)

    try:
        value = ev(ast.parse(text.strip(), mode="eval").body)
    except (SyntaxError, ValueError, ZeroDivisionError):
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
    return value


def number_list(n: int | None) -> Callable[[str], tuple[float, ...]]:
    """argparse type: ``n`` comma-separated numbers (any count if n is None)."""

    def parse(text: str) -> tuple[float, ...]:
        parts = text.split(",")
        if n is not None and len(parts) != n:
            raise argparse.ArgumentTypeError(
                f"expected {n} comma-separated numbers, got {len(parts)}: {text!r}"
            )
        return tuple(parse_number(p) for p in parts)

    return parse


def positive(text: str) -> float:
    """argparse type: a number > 0."""
    value = parse_number(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return value


def non_negative(text: str) -> float:
    """argparse type: a number ≥ 0."""
    value = parse_number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


MAX_NOISE_DEG = 45.0
"""Bearing noise std [deg], as in a config's ``perception.sigma_deg``."""
MAX_WORKERS = 64
"""Worker processes of a pool."""
MAX_STARTS = 100_000
"""Random starts of one ``bench-docking`` (1,000 take about five minutes on 2 cores)."""


def noise_deg(text: str) -> float:
    """argparse type: a bearing noise std in [0, 45] degrees."""
    value = non_negative(text)
    if value > MAX_NOISE_DEG:
        raise argparse.ArgumentTypeError(f"must be <= {MAX_NOISE_DEG:g} deg, got {text!r}")
    return value


def _int_at_least(text: str, low: int, high: int | None = None) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"must be >= {low}, got {text!r}")
    if high is not None and value > high:
        raise argparse.ArgumentTypeError(f"must be <= {high:,}, got {text!r}")
    return value


def seed_int(text: str) -> int:
    """argparse type: a non-negative integer seed."""
    return _int_at_least(text, 0)


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _int_at_least(text, 1)


def workers_int(text: str) -> int:
    """argparse type: a number of worker processes, 1 to :data:`MAX_WORKERS`."""
    return _int_at_least(text, 1, MAX_WORKERS)


def starts_int(text: str) -> int:
    """argparse type: a number of random starts, 1 to :data:`MAX_STARTS`."""
    return _int_at_least(text, 1, MAX_STARTS)


def endpoint(text: str) -> str:
    """argparse type: a zenoh endpoint to connect to, checked as a config's ``zenoh.connect``."""
    from artpark_protocol.config import check_endpoint

    try:
        return check_endpoint(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def check_run_length(duration: float, dt: float) -> None:
    """UserError unless ``--duration / --dt`` is a run that fits in memory
    (:data:`artpark_core.closed_loop.MAX_SAMPLES` steps) and is at least one step."""
    from artpark_core.closed_loop import MAX_SAMPLES
    from artpark_protocol.errors import UserError

    if duration < dt:
        raise UserError(f"--duration {duration:g} is shorter than --dt {dt:g}")
    if duration / dt > MAX_SAMPLES:
        raise UserError(f"--duration {duration:g} / --dt {dt:g} = {duration / dt:.3g} steps; "
                        f"at most {MAX_SAMPLES:,}")


def _registered(registry: Registry, text: str) -> str:
    try:
        registry.lookup(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def controller_name(text: str) -> str:
    """argparse type: a registered controller."""
    from artpark_core.controllers import CONTROLLERS

    return _registered(CONTROLLERS, text)


def estimator_name(text: str) -> str:
    """argparse type: a registered estimator."""
    from artpark_core.estimation import ESTIMATORS

    return _registered(ESTIMATORS, text)


def area_wxh(text: str) -> tuple[float, float]:
    """argparse type: ``WxH`` (or ``W,H``), two finite numbers [m]; their range is checked where
    they are used (as a config's ``modules.scatter.area``)."""
    parts = text.lower().replace(",", "x").split("x")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, e.g. 9x8, got {text!r}")
    w, h = (parse_number(p) for p in parts)
    return w, h
