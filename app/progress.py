"""Progress on a terminal: one self-overwriting line on stderr; silent (`Progress`) or a line a file (`Transfer`)
when stderr is not a terminal."""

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


class Transfer:
    """A download's bar: bytes done of the whole, the rate, the time left and the file now arriving. Not on a
    terminal, one line as each file's first bytes arrive."""

    def __init__(self, total_bytes: int, stream=None):
        self.total = total_bytes
        self.stream = stream or sys.stderr
        self.live = self.stream.isatty()
        self.start = time.perf_counter()
        self.path = self.arriving = None
        self.shown = 0.0
        self.before = 0

    def __call__(self, path: str, done_bytes: int) -> None:
        now = time.perf_counter()
        if path != self.path:
            self.path, self.before = path, done_bytes
        if not self.live:
            if done_bytes > self.before and path != self.arriving:
                self.arriving = path
                self.stream.write(f"fetching {path}\n")
                self.stream.flush()
            return
        if now - self.shown < 0.1 and done_bytes < self.total:
            return
        self.shown = now
        elapsed = now - self.start
        rate = done_bytes / elapsed if elapsed > 0 else 0.0
        left = f"{(self.total - done_bytes) / rate:4.0f} s left" if rate > 0 else "       "
        width = 24
        filled = int(width * done_bytes / max(self.total, 1))
        self.stream.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done_bytes / 1e6:6.1f}/{self.total / 1e6:.1f} MB"
                          f"  {rate / 1e6:5.1f} MB/s  {left}  {path[-40:]:40s}")
        self.stream.flush()

    def done(self) -> None:
        if self.live and self.path is not None:
            self.stream.write("\n")
            self.stream.flush()
