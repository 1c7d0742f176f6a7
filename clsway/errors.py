"""The project's own error types. Each carries the exit status the command line gives it: 2 for
bad input (nothing was written), 1 for a failure while running. Any other exception is a bug
and keeps its traceback."""
from __future__ import annotations


class ClswayError(Exception):
    """Base of every error clsway raises on purpose."""
    exit_code = 1


class InputError(ClswayError):
    """Bad input: a scene, an OBJ, a frame range, an output pattern. Exit status 2."""
    exit_code = 2


class SceneError(InputError, ValueError):
    """A scene that cannot be used; the message names the file, the key and the problem."""


class FrameRangeError(InputError, ValueError):
    """A frame range that is not of the form A, A-B or A-BxS (comma lists of them)."""


class PathError(InputError, ValueError):
    """A wind path that cannot be used (too few points, zero length, not finite)."""


class PatternError(InputError, ValueError):
    """An output name pattern without a run of # for the frame number."""


class DeviceError(ClswayError):
    """No usable OpenCL device, the one asked for does not exist, or the scene does not fit it."""


class CacheError(ClswayError):
    """A cache folder that cannot be read or written; the message names the file."""


class SimulationError(ClswayError):
    """The run went bad (NaN, inf or a runaway speed); names the frame, the stage and the tree."""


class ExrError(ClswayError):
    """An EXR that cannot be written or read."""


class OutputError(ClswayError):
    """An output file (a preview PNG or MP4) that cannot be written."""


class RenderSetupError(ClswayError):
    """Mitsuba cannot be set up as asked (variant, library)."""


class UsdError(InputError, ValueError):
    """A USD export that cannot be done as asked (options, or a top layer of another export)."""
