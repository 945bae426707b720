"""The one exception type that reaches the user as a one-line error and exit status 2."""


class UserError(Exception):
    """Bad input: a value out of range, a malformed file, an impossible request.

    The message must name the offending option or file, e.g.
    ``UserError("--length: must be a positive finite number, got -3")``.
    The CLI prints it on one line to stderr and exits with status 2.
    """


def as_number(option: str, value) -> float:
    """``float(value)``, or a UserError naming ``option`` (the one wording for every option)."""
    try:
        return float(value)
    except (TypeError, ValueError):
        raise UserError(f"{option}: {value!r} is not a number") from None
