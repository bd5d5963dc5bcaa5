"""The time column of a real log: stamps that jitter around a uniform grid, and gaps.

A logger that is not real-time stamps each sample a little late, by a varying amount, while
the drive sampled on its own clock; a log that was paused, or lost packets, has gaps. The
filters, the spline and the drive model assume uniform sampling within a stretch of data, so:

- a gap (a step longer than GAP_STEPS median steps) splits the file into segments, each an
  experiment of its own (measurement.Measurement.segments): nothing is bridged or resampled;
- within a segment, stamps within JITTER_STEPS of a step of the least-squares uniform grid
  through them are put on that grid (the samples are not touched: only their stamps), and
  the largest correction is said; stamps further off are left as they are, and the sampling
  check refuses them.
"""

from __future__ import annotations

import numpy as np

GAP_STEPS = 3.0  # a step this many median steps long is a gap
JITTER_STEPS = 0.25  # stamps within this fraction of a step of a uniform grid are jitter
UNIFORM = 1e-3  # of a step: stamps this close to the grid are left exactly as logged
RATE_TOLERANCE = 1e-3  # the contract's: every step (gaps aside) equals 1 / sample_rate_hz within it


def gaps(t: np.ndarray) -> np.ndarray:
    """Indices k with t[k + 1] - t[k] a gap."""
    dt = np.diff(t)
    return np.flatnonzero(dt > GAP_STEPS * float(np.median(dt))) if dt.size else np.array([], int)


def worst_step(t: np.ndarray, rate_hz: float) -> tuple[int, float]:
    """The step k (t[k] to t[k + 1]) furthest off 1 / rate_hz, gaps aside, and how far, relative."""
    off = np.abs(np.diff(t) * rate_hz - 1.0)
    off[gaps(t)] = 0.0
    k = int(np.argmax(off)) if off.size else 0
    return k, float(off[k]) if off.size else 0.0


def runs(t: np.ndarray) -> list[slice]:
    """The gap-free stretches of t."""
    cuts = [0, *(gaps(t) + 1).tolist(), len(t)]
    return [slice(a, b) for a, b in zip(cuts[:-1], cuts[1:])]


def restamped(t: np.ndarray) -> tuple[np.ndarray, float]:
    """t with every gap-free stretch whose stamps jitter within JITTER_STEPS put on its uniform
    grid, and the largest correction made (s; 0 when nothing was changed)."""
    out = np.array(t, float)
    worst = 0.0
    for r in runs(out):
        seg = out[r]
        if len(seg) < 3:
            continue
        k = np.arange(len(seg), dtype=float)
        slope, start = np.polyfit(k, seg - seg[0], 1)
        grid = seg[0] + start + slope * k
        off = float(np.max(np.abs(seg - grid)))
        if UNIFORM * slope < off <= JITTER_STEPS * slope:
            out[r] = grid
            worst = max(worst, off)
    return (out - out[0] if worst else out), worst  # time still from the first sample
