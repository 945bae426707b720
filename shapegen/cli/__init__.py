"""Command-line entry point: ``shapegen SUBCOMMAND ...``.

Each subcommand lives in its own module under :mod:`shapegen.cli.commands` and provides
``register(subparsers)`` (adds its parser and sets ``func``). This module only wires them
together, applies ``--config`` defaults and turns :class:`UserError` into exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import re
import sys

from shapegen._version import __version__
from shapegen.errors import UserError
from shapegen.threads import pin_environment
from shapegen import progress

# Before any subcommand imports numpy: one BLAS/OpenMP thread per process (results must not
# depend on the core count; worker processes of a pool inherit the setting).
pin_environment()

COMMANDS = ["init", "modes", "sweep", "simulate", "design", "convolve", "render", "build",
            "emulate", "bench", "hmi", "demo", "identify", "calibrate", "check-bands"]


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports bad usage in one line and exit status 2 (interfaces.md)."""

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(2, f"{self.prog}: error: {' '.join(str(message).split())}\n")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The full parser, or (``only``) just the one subcommand about to run (``""``: none).

    Importing a subcommand module may import scipy or compile nothing but still costs time;
    a script that runs ``shapegen modes`` should not pay for ``emulate``'s imports.
    """
    parser = OneLineParser(prog="shapegen", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"shapegen {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="SUBCOMMAND", parser_class=OneLineParser)
    sub.required = True
    if only == "":
        names = []                 # --version, or a bare command line: no subcommand is needed
    else:
        names = [only] if only in COMMANDS else COMMANDS
    for name in names:
        try:
            module = importlib.import_module(f".commands.{name.replace('-', '_')}", __package__)
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.endswith(f"commands.{name.replace('-', '_')}"):
                continue  # subcommand not built yet
            raise
        module.register(sub)
    return parser


# What each user-named path is, by argparse dest (the same names on every subcommand, so a new
# subcommand's --out/--plot/--csv is covered without a line here). ``init FILE`` is an output.
OUTPUT_DESTS = ("out", "plot", "csv", "vcd", "eeprom", "trace")
DIRECTORY_OUTPUTS = {("render", "out"), ("demo", "out")}
INPUT_DESTS = ("shaper", "files", "config", "params", "firmware", "directory", "logs", "schedule",
               "hoist_profile")


def _subcommand_parser(parser: argparse.ArgumentParser, command: str | None):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices.get(command)
    return None


def _display(action: argparse.Action) -> str:
    if action.option_strings:
        return action.option_strings[0]
    return action.metavar if isinstance(action.metavar, str) else action.dest.upper()


_NUMBER_SEPARATORS = re.compile(r"[,:]")


def _check_numbers(command: str | None, action: argparse.Action, values: list) -> None:
    """Every number an option carries (``20``, ``10,20,30``, ``0.1:0.2``) is finite and within its
    parameter's physical range (shapegen.settings.config.RANGES). A part that is no number at all is left
    to the subcommand, which says what it expected."""
    if not action.option_strings:
        return
    from shapegen.cli.parameters import parameter_of
    from shapegen.settings.ranges import check_range
    parameter = parameter_of(command, action.option_strings[0])
    if parameter is None:
        return
    for v in values:
        if isinstance(v, bool):
            continue
        if isinstance(v, (int, float)):
            check_range(parameter, v, action.option_strings[0])
            continue
        for part in _NUMBER_SEPARATORS.split(str(v)):
            try:
                float(part)
            except ValueError:
                continue
            check_range(parameter, part.strip(), action.option_strings[0])


def check_command_files(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """The one place every subcommand's user-named values are checked before any work:
    no option value is empty, every file output passes the output policy, and no output is an
    input or another output (shapegen.fileio)."""
    from shapegen import fileio
    command = getattr(args, "command", None)
    sub = _subcommand_parser(parser, command)
    if sub is None:
        return
    outputs, inputs = [], []
    actions = list(sub._actions)
    for nested in [a for a in actions if isinstance(a, argparse._SubParsersAction)]:
        chosen = nested.choices.get(getattr(args, nested.dest, None) or "")
        if chosen is not None:      # `bench --port P trace --vcd x --plot x`
            actions += [a for a in chosen._actions if a.dest not in {b.dest for b in actions}]
    for action in actions:
        value = getattr(args, action.dest, None)
        if action.dest in ("help", "func", "command") or value is None:
            continue
        values = value if isinstance(value, list) else [value]
        if any(isinstance(v, str) and not v.strip() for v in values):
            raise UserError(f"{_display(action)}: empty value")
        name = _display(action)
        _check_numbers(command, action, values)
        if action.dest in OUTPUT_DESTS or (command == "init" and action.dest == "file"):
            is_dir = (command, action.dest) in DIRECTORY_OUTPUTS
            for v in values:
                if not is_dir:
                    fileio.check_writable(v, name)
                outputs.append((name, str(v), is_dir))
        elif action.dest in INPUT_DESTS:
            # Only paths that exist can be overwritten (and `design --shaper KIND`,
            # `--schedule hoist` name no file).
            inputs += [(name, str(v)) for v in values
                       if isinstance(v, (str, os.PathLike)) and os.path.lexists(str(v))]
    fileio.check_distinct(outputs, inputs)


def _first_non_finite(obj, path: str = "") -> str | None:
    stack = [(obj, path)]
    while stack:
        o, p = stack.pop()
        if isinstance(o, float) and not math.isfinite(o):
            return p or "the result"
        if isinstance(o, dict):
            stack += [(v, f"{p}.{k}" if p else str(k)) for k, v in o.items()]
        elif isinstance(o, (list, tuple)):
            stack += [(v, f"{p}[{i}]") for i, v in enumerate(o)]
    return None


def emit_json(obj) -> None:
    """Print the machine-readable result: one JSON document, nothing else on stdout.

    The last line of defence of "non-finite is caught at the source": a NaN or infinity that got
    through every check is refused as one line naming the field, never printed or a traceback."""
    try:
        text = json.dumps(obj, indent=2, allow_nan=False)
    except ValueError:
        where = _first_non_finite(obj)
        raise UserError(f"{where}: not finite for these inputs (they are outside what the model "
                        f"computes; check the units)") from None
    sys.stdout.write(text + "\n")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    first = next((a for a in argv if not a.startswith("-")), None)
    if first is None and not {"-h", "--help"} & set(argv):
        first = ""                 # `shapegen --version` imports no subcommand module
    parser = build_parser(only=first)
    try:
        args = parser.parse_args(argv)
        if getattr(args, "config", None):
            from shapegen.cli.config_options import apply_config
            args = apply_config(parser, argv, args)
        check_command_files(parser, args)
        result = args.func(args)
    except UserError as exc:
        progress.finish(success=False)
        cmd = getattr(args, "command", None) if "args" in locals() else None
        from shapegen.cli.parameters import describe
        text = describe(exc, cmd, getattr(args, "config_where", None) if "args" in locals() else None)
        msg = " ".join(text.split())  # always one line
        sys.stderr.write(f"shapegen{' ' + cmd if cmd else ''}: error: {msg}\n")
        return 2
    except OSError as exc:  # e.g. an output path that cannot be written
        progress.finish(success=False)
        where = f"{exc.filename}: " if exc.filename else ""
        sys.stderr.write(f"shapegen: error: {where}{exc.strerror or exc}\n")
        return 2
    except KeyboardInterrupt:
        progress.finish(success=False)
        sys.stderr.write("shapegen: interrupted\n")
        return 130
    except BrokenPipeError:
        return 0
    except BaseException:
        progress.finish(success=False)
        raise
    progress.finish(success=True)
    return int(result or 0)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
