"""The `retarget` command line, sessions, outputs and the sample-data locator (the top layer)."""

import os

# Before numpy loads: our dense matrices are small (57 weights, 3x3 poses), and OpenBLAS's idle threads spin on
# the cores that tracking and llvmpipe need (a replay runs ~10 % faster on two cores). A user's setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
