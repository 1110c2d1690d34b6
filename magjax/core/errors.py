"""User-facing errors.

Anything a user can cause (a missing file, a wrong shape, an unknown speaker) raises a subclass of
``MagjaxError`` whose message is one line naming the thing and the fix. The CLI prints it as
``magjax: error: <message>`` and exits with status 2; ``--debug`` shows the traceback.
"""

from __future__ import annotations

from collections.abc import Mapping


class MagjaxError(Exception):
    """An error caused by input, answered with a one-line message that names the fix."""


class DataError(MagjaxError):
    """A data file (npz, wav, TextGrid, csv) is missing, malformed or inconsistent."""


class ConfigError(MagjaxError):
    """A config file, variant or override is wrong."""


class InputError(DataError):
    """A bad value of named inputs: ``template`` says ``{param}`` where an input goes, each placeholder the
    library parameter's name. ``str()`` names the parameters; ``labelled(labels)`` names them as ``labels``
    maps them (the CLI: each parameter's flag)."""

    def __init__(self, template: str, *params: str):
        self.template, self.params = template, params
        super().__init__(self.labelled({}))

    def labelled(self, labels: Mapping[str, str]) -> str:
        """The message with each parameter named as ``labels`` maps it (unmapped ones by their own name)."""
        return self.template.format(**{p: labels.get(p, p) for p in self.params})


class ModelFileError(MagjaxError):
    """A body-model or checkpoint file is missing, corrupt or of the wrong kind."""
