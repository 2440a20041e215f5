"""The exceptions a user reads.

Every error that a person can fix (a bad file, a wrong shape, an unknown plugin name, a bad
parameter) is a :class:`ReconError`. The CLI prints its message without a traceback and exits 2;
anything else is a bug and keeps its traceback.
"""


class ReconError(Exception):
    """An error with a message written for the user: where, what, and what would be right."""


class PipelineError(ReconError):
    """A pipeline file or override that does not validate."""


class PluginError(ReconError):
    """A plugin that cannot be found, loaded or registered."""


class ShapeError(ReconError):
    """A tensor or array whose shape does not fit the stage that receives it."""


class DataError(ReconError):
    """A dataset, sample or input file that is missing, corrupt or inconsistent."""


class CheckpointError(ReconError):
    """A checkpoint that cannot be read or does not describe a recon model."""
