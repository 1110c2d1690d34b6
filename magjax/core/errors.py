"""User-facing errors.

Anything a user can cause (a missing file, a wrong shape, an unknown speaker) raises a subclass of
``MagjaxError`` whose message is one line naming the thing and the fix. The CLI prints it as
``magjax: error: <message>`` and exits with status 2; ``--debug`` shows the traceback.
"""

from __future__ import annotations


class MagjaxError(Exception):
    """An error caused by input, answered with a one-line message that names the fix."""


class DataError(MagjaxError):
    """A data file (npz, wav, TextGrid, csv) is missing, malformed or inconsistent."""


class ConfigError(MagjaxError):
    """A config file, variant or override is wrong."""


class ModelFileError(MagjaxError):
    """A body-model or checkpoint file is missing, corrupt or of the wrong kind."""
