"""Errors that are the user's to fix.

Anything raised as :class:`TumblerError` (or a subclass) is reported by the
``tumbler`` command as a single line on stderr with a non-zero exit status,
never as a traceback. The message must name the file, the field or frame, and
what was expected.
"""


class TumblerError(Exception):
    """A problem with the user's input: a file, a config value, an option."""


class TrackFileError(TumblerError):
    """A track file that is missing, unreadable or does not follow the format."""


class ConfigError(TumblerError):
    """A configuration (scene, geometry, batch) file with a wrong or unknown value."""
