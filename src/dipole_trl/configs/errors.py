"""The one error of the configuration layer."""

__all__ = ["ConfigError"]


class ConfigError(ValueError):
    """A config field with a value it cannot take; the message names the field."""
