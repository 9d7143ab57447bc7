"""Where a session had no face: the spans of its records with none tracked (the face left, turned away, was
covered, or the camera showed nothing), and the lines that tell the user so while it goes on and at its end."""

from __future__ import annotations

from dataclasses import dataclass

# A face missing this long is said to be gone (seconds of the source's time): a blink of the detector (a hand
# passing, a frame of motion blur) is not worth a line.
GONE_S = 0.5


@dataclass
class Gap:
    """Frames `first`-`last` (the source's numbers) had no face; `start_s` seconds into the source, `seconds`
    long (up to the frame that had one again, or one frame past the last if none came)."""

    first: int
    last: int
    start_s: float
    seconds: float

    def __str__(self) -> str:
        return f"frames {self.first}-{self.last} ({self.seconds:.1f} s from {self.start_s:.1f} s)"


class Presence:
    """Follows a session's records in order (`note`), its time the records' timestamps."""

    def __init__(self, gone_s: float = GONE_S):
        self.gone_s = gone_s
        self.gaps: list[Gap] = []
        self._origin_ns = self._missing = self._last = None
        self._said = False
        self._step_ns = 0

    def _s(self, ns: int) -> float:
        return (ns - self._origin_ns) * 1e-9

    def note(self, record: dict) -> str | None:
        """The line to say at this record, if any: once a face has been missing `gone_s`, and when it comes back
        after that."""
        ns, frame = record["timestamp_ns"], record["frame"]
        if self._origin_ns is None:
            self._origin_ns = ns
        if self._last is not None and ns > self._last[0]:
            self._step_ns = ns - self._last[0]
        self._last = (ns, frame)
        if record["status"] != "tracked":
            self._missing = (*(self._missing or (ns, frame))[:2], frame)  # (since, first frame, last frame)
            if not self._said and (ns - self._missing[0]) * 1e-9 >= self.gone_s:
                self._said = True
                return f"no face since {self._s(self._missing[0]):.1f} s (frame {self._missing[1]}); going on"
            return None
        if self._missing is None:
            return None
        said, gap = self._said, self._close(ns)
        return f"the face is back at {self._s(ns):.1f} s (frame {frame}) after {gap.seconds:.1f} s" if said else None

    def _close(self, back_ns: int) -> Gap | None:
        """The open span ended where the face came back at `back_ns`; kept (and returned) if long enough."""
        (ns, first, last), said = self._missing, self._said
        self._missing, self._said = None, False
        gap = Gap(first, last, self._s(ns), (back_ns - ns) * 1e-9)
        if said or gap.seconds >= self.gone_s:
            self.gaps.append(gap)
            return gap
        return None

    def summary(self, most: int = 3) -> str | None:
        """The gaps, longest first (`most` named, the others counted), or None where the face never went."""
        if self._missing is not None:  # the source ended without the face
            self._close(self._last[0] + self._step_ns)
        if not self.gaps:
            return None
        longest = sorted(self.gaps, key=lambda g: -g.seconds)
        rest = len(longest) - most
        return (f"no face for {sum(g.seconds for g in self.gaps):.1f} s in all: "
                + ", ".join(str(g) for g in longest[:most]) + (f" and {rest} shorter" if rest > 0 else ""))
