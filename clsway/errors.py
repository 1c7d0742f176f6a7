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
    """A scene that cannot be used; the message names the file, the key and the problem. ``key``
    is the path of the key refused, e.g. ``("wind", 0, "stages", 1, "cone")`` (empty where no one
    key is: an unreadable file, a bad OBJ), so that a program can point at the key without parsing
    the message."""

    def __init__(self, message: str, key: tuple[str | int, ...] = ()):
        super().__init__(message)
        self.key = tuple(key)

    @classmethod
    def at(cls, origin: str, key: tuple[str | int, ...], problem: str) -> SceneError:
        """``origin: key: problem``, the key written as the message shows it and carried as ``key``."""
        return cls(f"{origin}: {key_text(key)}: {problem}", key)

    @property
    def field(self) -> str | None:
        """The key as the message writes it (``wind[0].stages[1].cone``), None where no key is."""
        return key_text(self.key) if self.key else None


def key_text(key: tuple[str | int, ...]) -> str:
    """A key path as messages write it: ``("wind", 0, "speed")`` -> ``wind[0].speed``."""
    return "".join(f"[{k}]" if isinstance(k, int) else f".{k}" if i else k for i, k in enumerate(key))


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
