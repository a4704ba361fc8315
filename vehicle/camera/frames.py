"""The camera node's frame buffer and which frame answers a query (sans-IO).

Theory of operation
-------------------
A source shell (RTP, V4L2, file, stills folder) pushes each decoded frame as a
:class:`Frame`: its time of taking on the node's mission clock (``taken_s``, already
corrected for the source's latency or clock offset), a sharpness score, the
exposure metadata the source knows, and an opaque ``image`` (a decoder frame, a
numpy array: the shell turns it into RGB only for the frame that is sent, so a
30 fps stream costs one colour conversion per query, not thirty a second).

:class:`FrameBuffer` keeps the last ``keep`` frames. :meth:`FrameBuffer.choose`
answers a query at ``now_s``:

* ``latest``: the newest frame;
* ``sharpest`` (``sharpest:N``): of the newest N frames, the one with the largest
  sharpness (ties go to the newer), so a frame blurred by motion or a focus hunt
  is passed over for a crisp one at most N frames older.

and refuses (:class:`NoFrame`, with a ``reason`` the node counts): ``no_frame``
(nothing yet), ``stale`` (the newest frame is older than ``max_age_s``: the
stream died or the folder stopped filling), ``future`` (taken after ``now_s`` by
more than a small tolerance: a clock offset set wrong).

:func:`sharpness` is the variance of a 4-neighbour Laplacian of a grey image
(Pech-Pacheco et al. 2000's focus measure), on every ``step``-th pixel so a 1080p
frame costs well under a millisecond.

:class:`StreamClock` stamps a streamed frame from the stream's own timestamps (RTP's
90 kHz clock, a file's pts) rather than from its arrival: the arrival of frame k is
``taken_k + latency + queueing_k``, queueing >= 0 (network, decoder), so the least
``arrival - pts`` over the last ``window_s`` is ``latency`` plus the least queueing,
and ``pts + that`` is the arrival the frame would have had without jitter. The
configured latency is subtracted from that. Timestamps that go back by more than
``max_jump_s`` (the sender restarted or rebooted) or an offset that drops by more than ``max_jump_s`` start
over; a late arrival never does (a stall of the receiver is queueing, not a jump).

Invariants: pure; frames are kept in the order pushed; ``taken_s`` is not required
to increase (a stills folder may deliver out of order), and choice is by arrival
order, which is the order of taking for every streaming source.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Frame", "FrameBuffer", "FrameChoice", "NoFrame", "StreamClock", "sharpness", "parse_choice"]

#: A frame may be up to this far in the node's future (rounding of a stills camera's sub-seconds).
FUTURE_TOLERANCE_S = 0.05


class NoFrame(Exception):
    """No frame can answer now; ``reason``: ``no_frame``, ``stale`` or ``future``."""

    def __init__(self, reason: str, text: str) -> None:
        super().__init__(text)
        self.reason = reason


@dataclass(frozen=True, slots=True, kw_only=True)
class Frame:
    taken_s: float  # node mission seconds at which the image was taken
    image: Any  # what the shell knows how to turn into RGB
    sharpness: float = 0.0
    meta: dict = field(default_factory=dict)  # exposure_s, iso, f_number, source, time_from ...


@dataclass(frozen=True, slots=True)
class FrameChoice:
    mode: str = "latest"  # "latest" | "sharpest"
    n: int = 1

    def __str__(self) -> str:
        return self.mode if self.mode == "latest" else f"sharpest:{self.n}"


def parse_choice(text: str) -> FrameChoice:
    """``latest`` or ``sharpest:N`` (N in 1..300). ValueError saying what is accepted."""
    if text == "latest":
        return FrameChoice("latest", 1)
    head, _, tail = str(text).partition(":")
    if head == "sharpest":
        try:
            n = int(tail) if tail else 10
        except ValueError:
            n = -1
        if 1 <= n <= 300:
            return FrameChoice("sharpest", n)
    raise ValueError(f"expected 'latest' or 'sharpest:N' with N in 1..300, got {text!r}")


class FrameBuffer:
    def __init__(self, *, keep: int = 30, max_age_s: float = 5.0) -> None:
        if not (isinstance(keep, int) and keep >= 1):
            raise ValueError(f"keep: must be a whole number >= 1, got {keep!r}")
        if not (isinstance(max_age_s, (int, float)) and max_age_s > 0):
            raise ValueError(f"max_age_s: must be > 0, got {max_age_s!r}")
        self.keep, self.max_age_s = keep, float(max_age_s)
        self._frames: collections.deque[Frame] = collections.deque(maxlen=keep)
        self.pushed = 0

    def __len__(self) -> int:
        return len(self._frames)

    def push(self, frame: Frame) -> None:
        self._frames.append(frame)
        self.pushed += 1

    def newest(self) -> Frame | None:
        return self._frames[-1] if self._frames else None

    def choose(self, now_s: float, choice: FrameChoice = FrameChoice()) -> Frame:
        frames = list(self._frames)  # a snapshot: the source thread may push meanwhile
        if not frames:
            raise NoFrame("no_frame", "no frame from the source yet")
        newest = frames[-1]
        age = now_s - newest.taken_s
        if age > self.max_age_s:
            raise NoFrame(
                "stale",
                f"the newest frame is {age:.1f} s old (more than {self.max_age_s:g} s): is the source still sending?",
            )
        if age < -FUTURE_TOLERANCE_S:
            raise NoFrame("future", f"the newest frame is {-age:.2f} s in the future: check the clock offset")
        if choice.mode == "latest":
            return newest
        window = frames[-choice.n :]
        best = window[-1]
        for f in reversed(window):  # newest first, so ties keep the newer frame
            if f.sharpness > best.sharpness:
                best = f
        return best


def sharpness(grey: np.ndarray, step: int = 4) -> float:
    """Variance of the 4-neighbour Laplacian of ``grey`` (2-D, any dtype) sampled every ``step`` pixels."""
    g = np.asarray(grey)
    if g.ndim != 2 or min(g.shape) < 3 * step:
        return 0.0
    g = g[::step, ::step].astype(np.float32)
    lap = g[1:-1, :-2] + g[1:-1, 2:] + g[:-2, 1:-1] + g[2:, 1:-1] - 4.0 * g[1:-1, 1:-1]
    v = float(lap.var())
    return v if math.isfinite(v) else 0.0


class StreamClock:
    """Maps a stream's timestamps to node time without the arrival jitter (module doc)."""

    def __init__(self, *, window_s: float = 10.0, max_jump_s: float = 1.0) -> None:
        self.window_s, self.max_jump_s = float(window_s), float(max_jump_s)
        self._offsets: collections.deque[tuple[float, float]] = collections.deque()  # (arrival, offset)
        self.resets = 0
        self._last_pts = -math.inf

    @property
    def offset_s(self) -> float | None:
        """The least ``arrival - pts`` in the window (None before the first frame)."""
        return min(o for _, o in self._offsets) if self._offsets else None

    def stamp(self, pts_s: float, arrival_s: float) -> float:
        """Node time at which a frame with timestamp ``pts_s`` (seconds) would have arrived unjittered."""
        d = arrival_s - pts_s
        if self._offsets:
            best = min(o for _, o in self._offsets)
            # The sender's clock went back (a reboot, a restarted stream) or jumped ahead: start over. A late
            # arrival (a stall here, a queue) is not a jump: the least delay in the window stays the answer.
            if pts_s < self._last_pts - self.max_jump_s or d < best - self.max_jump_s:
                self._offsets.clear()
                self.resets += 1
                self._last_pts = -math.inf
        self._last_pts = max(self._last_pts, pts_s)  # B-frames come a little out of order: not a jump
        self._offsets.append((arrival_s, d))
        while self._offsets and self._offsets[0][0] < arrival_s - self.window_s:
            self._offsets.popleft()
        return pts_s + min(o for _, o in self._offsets)
