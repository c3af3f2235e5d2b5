"""Exceptions that reach the user as one line (the CLI prints ``str(err)`` and exits 2)."""


class HairjaxError(Exception):
    """Base class: a user-facing error whose message names the file/key and the bad value."""


class HairFileError(HairjaxError):
    """A ``.hair`` file that is truncated, corrupt or holds values we cannot render."""


class ConfigError(HairjaxError):
    """A config key that is unknown, of the wrong type, or of an impossible value."""


class StatusError(HairjaxError):
    """A status flag raised inside a trace (capacity exceeded, invariant broken)."""
