"""Progress on a terminal: one self-overwriting line on stderr, silent when stderr is not a terminal."""

import sys
import time


class Progress:
    def __init__(self, stream=None):
        self.stream = stream or sys.stderr
        self.live = self.stream.isatty()
        self.start = time.perf_counter()

    def __call__(self, stage: str, done: int, total: int, note: str = "") -> None:
        if not self.live:
            return
        width = 24
        filled = int(width * done / max(total, 1))
        elapsed = time.perf_counter() - self.start
        self.stream.write(f"\r{stage:10s} [{'#' * filled}{'.' * (width - filled)}] {done}/{total}  {elapsed:5.1f} s"
                          f"{'  ' + note if note else ''}")
        self.stream.flush()

    def rate_note(self, done: int, total: int) -> str:
        """Items a second and the time left at that rate."""
        elapsed = time.perf_counter() - self.start
        rate = done / elapsed if elapsed > 0 else 0.0
        return f"{rate:.2f}/s, {(total - done) / rate:.0f} s left" if rate > 0 else ""

    def done(self) -> None:
        if self.live:
            self.stream.write("\n")
            self.stream.flush()
