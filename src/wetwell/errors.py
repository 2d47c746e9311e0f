"""The project's exceptions.

Every error names the input (file, field or column), what was expected, what
was found, and how to fix it. The CLI prints the message without a traceback.
"""

from __future__ import annotations


class WetwellError(Exception):
    """Base class: an error whose message is meant for the user, not a traceback."""


class ConfigError(WetwellError):
    """A station file, tag map or training config is invalid."""


class DataError(WetwellError):
    """A SCADA export or an intermediate data file cannot be used as it is."""


class ModelError(WetwellError):
    """A saved model or policy does not fit the station or layout it is used with."""
