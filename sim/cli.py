"""The ``quadnav`` command line: one subcommand module per capability in ``sim.commands``.

Each module in :data:`COMMANDS` defines ``register(subparsers)``, which adds its parser and
sets ``func`` (a callable taking the parsed arguments and returning an exit code). This
function turns user errors into one line on stderr and the contract's exit codes:
0 success, 2 bad input, 3 mission not completed, 1 internal error.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
import traceback
from collections.abc import Sequence

from maps.errors import BadInputError, MissionError
from sim.runner import use_one_core

COMMANDS = [
    "sim.commands.paper",
    "sim.commands.map",
    "sim.commands.scan",
    "sim.commands.flight",
    "sim.commands.bench",
    "sim.commands.slam",
    "sim.commands.view",
    "sim.commands.eval",
]


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors as one line and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    """The full ``quadnav`` parser with every registered subcommand."""
    parser = _Parser(
        prog="quadnav", description="quadnav: indoor quadrotor navigation and mapping stack"
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in COMMANDS:
        importlib.import_module(name).register(sub)
    return parser


_NUMBER_START = re.compile(r"^-\.?\d")  # "-0.5,1", "-.5,2,1": a value, not an option
_PLAIN_NEGATIVE = re.compile(r"^-\d+$|^-\d*\.\d+$")  # what argparse itself takes as a value


def attach_negative_values(argv: Sequence[str]) -> list[str]:
    """``argv`` with each option followed by a value that begins with a minus sign and a
    digit joined to it (``--start -0.5,1`` -> ``--start=-0.5,1``). argparse takes a token
    starting with "-" for an option unless it is one plain negative number, so coordinate
    lists with a negative first value (``X,Y``; a map's origin is often negative) would be
    refused as a missing argument. A plain negative number is left alone (argparse takes it,
    also as one of several values: ``--pose -1 2 0``)."""
    out: list[str] = []
    for tok in argv:
        joins = _NUMBER_START.match(tok) and not _PLAIN_NEGATIVE.match(tok)
        if joins and out and out[-1].startswith("--") and "=" not in out[-1]:
            out[-1] = f"{out[-1]}={tok}"
        else:
            out.append(tok)
    return out


def _interrupted(command: str) -> int:
    """Ctrl-C: one line, exit code 130."""
    sys.stderr.write(f"quadnav {command}: interrupted\n")
    return 130


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``quadnav`` console script; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(attach_negative_values(sys.argv[1:] if argv is None else argv))
    use_one_core()
    try:
        return int(args.func(args) or 0)
    except BadInputError as exc:
        sys.stderr.write(f"quadnav {args.command}: error: {exc}\n")
        return 2
    except MissionError as exc:
        sys.stderr.write(f"quadnav {args.command}: mission failed: {exc}\n")
        return 3
    except KeyboardInterrupt:
        return _interrupted(args.command)
    except Exception as exc:  # noqa: BLE001 - the last line of defence: one line, exit 1
        if isinstance(exc, SystemError) and isinstance(exc.__cause__, KeyboardInterrupt):
            return _interrupted(args.command)  # Ctrl-C inside a compiled (numba) kernel
        if os.environ.get("QUADNAV_DEBUG"):
            traceback.print_exc()
        sys.stderr.write(
            f"quadnav {args.command}: internal error: {type(exc).__name__}: {exc} "
            "(set QUADNAV_DEBUG=1 for the traceback)\n"
        )
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
