"""``--config FILE`` on the command line: the file's values become the subcommand's defaults.

The key → option mapping is data in :data:`shapegen.settings.config.CLI_MAP`; this module is the
argparse side of it (which options the user typed, converting a key's value into what argparse
would have stored), so nothing below the CLI needs argparse.
"""

from __future__ import annotations

import argparse
from typing import Any

from shapegen.cli.parameters import describe
from shapegen.errors import UserError
from shapegen.settings.config import CLI_MAP, Config, load_config

class _Unset:
    """Marks an option the user did not type (argparse gives no other way to know)."""

    def __repr__(self) -> str:  # pragma: no cover - debugging aid
        return "<unset>"


_UNSET = _Unset()


def _subparser(parser: argparse.ArgumentParser, command: str) -> argparse.ArgumentParser | None:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices.get(command)
    return None


def _explicit_dests(parser: argparse.ArgumentParser, sub: argparse.ArgumentParser,
                    argv: list[str]) -> set[str]:
    """The dests the user set on the command line: re-parse with every default replaced."""
    saved = [(a, a.default) for a in sub._actions]
    try:
        for a, _ in saved:
            # Repeatable and counting actions build on their default; None is their "absent".
            repeatable = isinstance(a, (argparse._AppendAction, argparse._AppendConstAction,
                                        argparse._CountAction)) or a.__class__.__name__ == "_ExtendAction"
            a.default = None if repeatable else _UNSET
        ns = parser.parse_args(argv)
    finally:
        for a, d in saved:
            a.default = d
    return {dest for dest, v in vars(ns).items() if v is not _UNSET and v is not None
            and not (dest == "func")}


def _convert(action: argparse.Action, text: Any, where: str) -> Any:
    """Turn a config-derived command-line text into what argparse would have stored."""
    if isinstance(text, bool):
        return text
    if isinstance(text, list):
        return [_convert(action, t, where) for t in text]
    value: Any = text
    if callable(action.type):
        try:
            value = action.type(text)
        except UserError as exc:
            raise UserError(f"{where}: {describe(exc)}") from None
        except (ValueError, TypeError, argparse.ArgumentTypeError) as exc:
            raise UserError(f"{where}: {text!r} is not valid for {action.option_strings[0]} ({exc})") from None
    if action.choices is not None and value not in action.choices:
        raise UserError(f"{where}: {value!r} is not one of {', '.join(map(str, action.choices))} "
                        f"(as required by {action.option_strings[0]})")
    return value


def config_defaults(cfg: Config, sub: argparse.ArgumentParser, command: str,
                    explicit: set[str] = frozenset()) -> dict[str, tuple[Any, str]]:
    """For one subcommand: ``{dest: (value, where)}`` from the configuration.

    ``explicit``: the dests the user typed (their conflicting defaults are left out).
    """
    by_option = {opt: a for a in sub._actions for opt in a.option_strings}
    out: dict[str, tuple[Any, str]] = {}
    for m in CLI_MAP:
        if m.commands is not None and command not in m.commands:
            continue
        if any(o in by_option and by_option[o].dest in explicit for o in m.conflicts):
            continue
        action = by_option.get(m.option)
        if action is None or action.dest in out:
            continue
        text = m.value(cfg)
        if text is None:
            continue
        section, name = m.keys[0].split(".", 1)
        where = cfg.where(section, name)
        if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
            value = bool(text)
        else:
            if isinstance(text, list) and not isinstance(action, argparse._AppendAction) \
                    and action.nargs in (None, "?"):
                text = ",".join(text)
            value = _convert(action, text, where)
            if isinstance(action, argparse._AppendAction) and not isinstance(value, list):
                value = [value]
        out[action.dest] = (value, where)
    return out


def apply_config(parser: argparse.ArgumentParser, argv: list[str], args: argparse.Namespace):
    """The CLI's ``--config`` hook: options the user did not type take the file's values.

    Also attaches the validated :class:`Config` as ``args.config_data`` (for ``demo``).
    """
    cfg = load_config(args.config)
    args.config_data = cfg
    command = getattr(args, "command", None)
    sub = _subparser(parser, command) if command else None
    if sub is None:
        return args
    explicit = _explicit_dests(parser, sub, argv)
    option_of_dest = {a.dest: a.option_strings[0] for a in sub._actions if a.option_strings}
    #: option -> where its value came from (shapegen.cli.parameters.describe names it)
    args.config_where = {}
    for dest, (value, where) in config_defaults(cfg, sub, command, explicit).items():
        if dest not in explicit:
            setattr(args, dest, value)
            args.config_where[option_of_dest[dest]] = where
    return args
