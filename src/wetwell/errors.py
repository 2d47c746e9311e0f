"""The project's exceptions.

Every error names the input (file, field or column), what was expected, what
was found, and how to fix it. The CLI prints the message without a traceback.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pydantic import ValidationError


class WetwellError(Exception):
    """Base class: an error whose message is meant for the user, not a traceback."""


class ConfigError(WetwellError):
    """A station file, tag map or training config is invalid."""


class DataError(WetwellError):
    """A SCADA export or an intermediate data file cannot be used as it is."""


class ModelError(WetwellError):
    """A saved model or policy does not fit the station or layout it is used with."""


def validation_message(source: str, what: str, err: ValidationError, unknown_key_hint: str) -> str:
    """One line per problem of a pydantic validation: field path, value, rule broken."""
    lines = [f"{source}: invalid {what} ({err.error_count()} problem(s))"]
    for e in err.errors():
        loc = ".".join(str(x) for x in e["loc"]) or "(top level)"
        value = e.get("input")
        shown = repr(value) if not isinstance(value, dict | list) else type(value).__name__
        msg = e["msg"].removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            msg = f"unknown key; {unknown_key_hint}"
        lines.append(f"  - {loc} = {shown}: {msg}")
    return "\n".join(lines)
