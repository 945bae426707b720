"""The one exception type that reaches the user as a one-line error and exit status 2."""

from __future__ import annotations


class UserError(Exception):
    """Bad input: a value out of range, a malformed file, an impossible request.

    The message names what is wrong first. In the library that is the *parameter* — a function's
    argument or a setting's name — given again as ``param`` (a name, or a tuple of names for an
    error about several): ``UserError("vtol: must be in (0, 1), got 2", param="vtol")``. The CLI
    shows each parameter as the option that set it (``--vtol``) or, for a value from a
    configuration file, as ``file:line: [section] key`` — in one place,
    :func:`shapegen.cli.parameters.describe` — and prints the result on one line to stderr with
    exit status 2. A message without ``param`` (a file, an option named by the CLI itself) is
    shown as it is.
    """

    def __init__(self, message: str = "", *, param: str | tuple[str, ...] | None = None):
        super().__init__(message)
        self.param = param

    def prefixed(self, prefix: str) -> "UserError":
        """The same error with ``prefix`` in front (the parameter still known)."""
        return UserError(f"{prefix}{self}", param=self.param)


def as_number(param: str, value) -> float:
    """``float(value)``, or a UserError naming ``param`` (the one wording for every number)."""
    try:
        return float(value)
    except (TypeError, ValueError):
        raise UserError(f"{param}: {value!r} is not a number", param=param) from None


def lead(where: str) -> str:
    """The parameter a where-text names first (``"firmware /x/y.json"`` → ``"firmware"``)."""
    return str(where).split(" ", 1)[0]
