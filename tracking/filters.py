"""The One Euro filter (Casiez, Roussel & Vogel, CHI 2012): low-pass whose cut-off rises with speed, so slow
motion is smoothed and fast motion (a blink) is not lagged."""

from __future__ import annotations

import numpy as np


class OneEuro:
    """Filters arrays of any shape; `min_cutoff` (Hz) sets the smoothing at rest, `beta` how fast it opens up."""

    def __init__(self, min_cutoff: float = 1.0, beta: float = 0.0, d_cutoff: float = 1.0):
        self.min_cutoff, self.beta, self.d_cutoff = min_cutoff, beta, d_cutoff
        self.x = self.dx = self.t = None

    @staticmethod
    def _alpha(cutoff, dt):
        tau = 1.0 / (2 * np.pi * cutoff)
        return 1.0 / (1.0 + tau / dt)

    def __call__(self, x, t: float):
        x = np.asarray(x, dtype=np.float64)
        if self.x is None:
            self.x, self.dx, self.t = x.copy(), np.zeros_like(x), t
            return x.copy()
        if t <= self.t:  # a duplicate or out-of-order sample does not move the filter
            return self.x.copy()
        dt = t - self.t
        dx = (x - self.x) / dt
        a_d = self._alpha(self.d_cutoff, dt)
        self.dx = a_d * dx + (1 - a_d) * self.dx
        cutoff = self.min_cutoff + self.beta * np.abs(self.dx)
        a = self._alpha(cutoff, dt)
        self.x = a * x + (1 - a) * self.x
        self.t = t
        return self.x.copy()

    def reset(self):
        self.x = self.dx = self.t = None
