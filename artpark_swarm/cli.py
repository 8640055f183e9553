"""The ``artpark-swarm`` command line.

Each subcommand lives in its own module, which provides ``configure(name, parser)`` and
``run(args) -> int`` (the exit code). Modules keep heavy imports (zenoh, rerun, matplotlib)
inside their functions so that ``--help`` and argument errors stay fast.

Ctrl-C at any moment — while Python imports this module and the commands, while the config
loads, while a swarm starts — ends with one line ``artpark-swarm: interrupted`` and exit code
130, never a traceback (only the interpreter's own start-up, before this file runs, is out of
its reach).
"""

from __future__ import annotations

import signal  # built in, already loaded
import sys

INTERRUPTED = 130
"""Exit code after Ctrl-C (128 + SIGINT)."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C, raised by this command's own SIGINT handler. Its own class, not the interpreter's:
    Python re-kills itself with SIGINT at exit (code −2, not 130) when a KeyboardInterrupt it
    raised crossed an import, even one that was caught later."""


class _OnSigint:
    """The SIGINT handler until a command installs its own: raises :class:`Interrupted` and
    remembers it fired (:attr:`fired`). Python swallows an exception raised inside a weakref
    callback or a ``__del__`` (and prints "Exception ignored in ...": not this one, see
    :func:`_unraisable`): a Ctrl-C that lands in one — importlib's module locks have such
    callbacks — is then seen only here, by :func:`main` and by the
    :class:`~artpark_protocol.runtime.StopFlag` that takes over from this handler (it starts set
    when the handler it replaces has fired)."""

    fired = False

    def __call__(self, _signum: int, _frame: object) -> None:
        self.fired = True
        raise Interrupted


_ON_SIGINT = _OnSigint()
signal.signal(signal.SIGINT, _ON_SIGINT)


def _unraisable(unraisable: sys.UnraisableHookArgs) -> None:
    """An :class:`Interrupted` that Python swallowed is not printed (the handler remembers it);
    anything else as Python prints it."""
    if not isinstance(unraisable.exc_value, Interrupted):
        sys.__unraisablehook__(unraisable)


sys.unraisablehook = _unraisable


def _interrupted() -> int:
    sys.stderr.write("artpark-swarm: interrupted\n")
    return INTERRUPTED


try:
    import argparse
    import importlib
    from collections.abc import Sequence

    from artpark_protocol.errors import UserError
except KeyboardInterrupt:
    raise SystemExit(_interrupted()) from None

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "up": (
        "artpark_swarm.swarm_cli",
        "run a swarm: coordinator, recorder and one process per module",
    ),
    "module": ("artpark_swarm.swarm_cli", "run one module process that joins a running swarm"),
    "validate": ("artpark_swarm.swarm_cli", "check a swarm config file"),
    "schema": ("artpark_swarm.swarm_cli", "print the JSON Schema of swarm config files"),
    "scatter": ("artpark_swarm.scatter_cli",
                "write a config of modules scattered at random (the list written out)"),
    "park": ("artpark_swarm.park", "simulate one module parking at a fixed target"),
    "paper": ("artpark_swarm.park", "reproduce the paper's section 6 (Figs 3-6)"),
    "bench-docking": (
        "artpark_swarm.bench_docking",
        "Monte Carlo comparison of docking controllers",
    ),
    "bench-assembly": (
        "artpark_swarm.bench_assembly",
        "assemble real swarms on random scatters, per size and strategy",
    ),
    "chaos": (
        "artpark_swarm.chaos",
        "kill processes of real swarm runs at random and measure the recovery",
    ),
}


DESCRIPTION = ("Simulate teams of center-articulated robot modules that split up, drive "
               "about and park against each other into one chain: each module its own "
               "process on a loopback Zenoh bus, every run recorded for the Rerun viewer.")
"""What ``artpark-swarm --help`` says the command does."""


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error message and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="artpark-swarm", description=DESCRIPTION)
    sub = parser.add_subparsers(
        dest="command", required=True, metavar="COMMAND", parser_class=_Parser
    )
    for name, (mod_name, help_text) in COMMANDS.items():
        mod = importlib.import_module(mod_name)
        p = sub.add_parser(name, help=help_text, description=help_text)
        mod.configure(name, p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        code = _main(argv)
    except KeyboardInterrupt:
        return _interrupted()
    except ImportError:
        # Ctrl-C inside an extension module's own import (numpy's C core importing datetime)
        # comes out as that module's ImportError, the KeyboardInterrupt swallowed
        if _ON_SIGINT.fired:
            return _interrupted()
        raise
    if _ON_SIGINT.fired and code != INTERRUPTED:  # (a Ctrl-C swallowed on the way)
        return _interrupted()
    return code


def _main(argv: Sequence[str] | None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, or a bad argument (already reported on one line)
        return exc.code if isinstance(exc.code, int) else 2
    try:
        code = args._run(args)
    except UserError as exc:
        sys.stderr.write(f"artpark-swarm {args.command}: error: {exc}\n")
        return 2
    return int(code or 0)


if __name__ == "__main__":
    raise SystemExit(main())
