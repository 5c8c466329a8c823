"""The one exception type the library raises for bad input; the CLI turns it into a one-line error."""

from __future__ import annotations

from pydantic import ValidationError


class PilotsimError(ValueError):
    """Bad input or an impossible request, with a message fit to show a user as it is."""


def describe_validation_error(exc: ValidationError, what: str = "") -> str:
    """One line from a pydantic ValidationError: where, what was given, what was expected."""
    parts = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err.get("loc", ()))
        msg = err.get("msg", "invalid").removeprefix("Value error, ")
        if err.get("type") == "extra_forbidden":
            msg = "unknown parameter"
        given = err.get("input")
        where = f"{loc}: " if loc else ""
        if loc and err.get("type") != "missing" and not isinstance(given, (dict, list)):
            parts.append(f"{where}{msg} (got {given!r})")
        elif loc and err.get("type") == "extra_forbidden":  # a table: its start names what it was
            text = repr(given)
            parts.append(f"{where}{msg} (got {text if len(text) <= 40 else text[:37] + '...'})")
        else:
            parts.append(f"{where}{msg}")
    prefix = f"{what}: " if what else ""
    return prefix + "; ".join(parts)
