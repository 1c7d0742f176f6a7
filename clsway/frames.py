"""Frame ranges as farms write them, and progress reporting for batch runs."""
from __future__ import annotations

import re
import sys
import time

from .errors import FrameRangeError

_ITEM = re.compile(r"^(\d+)(?:-(\d+)(?:x(\d+))?)?$")


def as_frame_list(frames, default) -> list[int]:
    """``frames`` as a list: a range string (or one frame) parsed, a list as it is, nothing: ``default``."""
    if isinstance(frames, (str, int)):
        return parse_frames(frames)
    return list(frames) if frames else list(default)


def with_neighbours(frames: list[int]) -> list[int]:
    """``frames`` and one frame past each end (never below 0): what a range with motion vectors
    needs simulated, so that every rendered frame has both of its vectors."""
    return sorted(set(frames) | {max(frames) + 1} | ({min(frames) - 1} if min(frames) > 0 else set()))


def parse_frames(text) -> list[int]:
    """``'7'``, ``'1-300'``, ``'1-300x2'``, ``'1-10,20,30-40x5'`` -> sorted unique frame numbers.

    The farm managers' syntax, and only it: a range must ascend and its step be >= 1, so that a
    typo is an error rather than a surprise set of frames.
    """
    if isinstance(text, int) and not isinstance(text, bool):
        text = str(text)
    if not isinstance(text, str) or not text.strip():
        raise FrameRangeError(f"frame range must be a non-empty string like '1-48', got {text!r}")
    frames: set[int] = set()
    for part in text.split(","):
        item = part.strip()
        match = _ITEM.match(item)
        if not match:
            raise FrameRangeError(f"frame range {text!r}: {item!r} is not of the form A, A-B or A-BxS (A, B, S whole numbers >= 0)")
        start = int(match[1])
        end = int(match[2]) if match[2] is not None else start
        step = int(match[3]) if match[3] is not None else 1
        if end < start:
            raise FrameRangeError(f"frame range {text!r}: {item!r} ends before it starts")
        if step < 1:
            raise FrameRangeError(f"frame range {text!r}: {item!r} has step {step}; it must be >= 1")
        frames.update(range(start, end + 1, step))
    return sorted(frames)


class Progress:
    """A tqdm bar (frames done, time left) on a terminal; plain ``Progress: NN%`` lines
    otherwise, which Deadline, OpenCue, Tractor and friends parse."""

    def __init__(self, total: int, label: str = "frames", stream=None, enabled: bool = True, unit: str = "frame",
                 prefix: str = "Progress"):
        self.total = max(int(total), 1)
        self.done = 0
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self._bar = None
        self._last_percent = -1
        self._start = time.monotonic()
        self.unit = unit
        self.prefix = prefix  # farms parse "Progress:"; a start-up's steps say "Start-up:" instead
        if enabled and getattr(self.stream, "isatty", lambda: False)():
            from tqdm import tqdm

            self._bar = tqdm(total=total, unit=unit, desc=label, file=self.stream, dynamic_ncols=True)

    def update(self, n: int = 1) -> None:
        self.done += n
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.update(n)
            return
        percent = int(100 * self.done / self.total)
        if percent != self._last_percent:
            self._last_percent = percent
            elapsed = time.monotonic() - self._start
            left = elapsed / self.done * (self.total - self.done) if self.done else 0.0
            print(f"{self.prefix}: {percent}% ({self.done}/{self.total} {self.unit}s, {left:.0f} s left)", file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
