"""Titration curve analysis: the first derivative of pH and its inflection points.

Volumes are the total NaOH dispensed, in mL, in the order of the additions (they need not be
evenly spaced: a gravity-fed dispenser drifts). The paper's data file has the columns
``total_dispensed_ml``, ``measured_pH`` and ``pH_first_derivative``; ``ph_first_derivative``
gives the last, one value per row.

An inflection is a maximum of dpH/dV. ``find_inflections`` takes the slope of each interval
between two additions, keeps the local maxima that stand out (their prominence, as in
topography: height above the higher of the two lowest points that separate them from a higher
peak, at least ``min_prominence_fraction`` of the steepest slope), refines each peak's volume by
a parabola through the three slopes around it, and reads the pH there off the curve.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike


@dataclass(frozen=True)
class Inflection:
    """A maximum of dpH/dV: at ``volume_ml`` of base added, ``ph`` there, ``slope`` in pH/mL."""

    volume_ml: float
    ph: float
    slope_ph_per_ml: float


@dataclass
class TitrationCurve:
    """A titration as it is measured, one addition at a time: ``rows`` of (total mL of titrant, pH) in
    the order they were read, each with its slope from the row before (the data file's
    ``pH_first_derivative``, a backward difference: known when the row is read, unlike
    ``ph_first_derivative``'s central one). A titration's first row is the pH read before the first
    addition, at 0 mL, when there was such a reading."""

    rows: list[tuple] = field(default_factory=list)

    def slope_to(self, total_ml: float, ph: float) -> float | None:
        """dpH/dV from the last row to (``total_ml``, ``ph``), pH/mL; None on the first row or when no
        titrant was added since the last one."""
        if not self.rows:
            return None
        v0, p0 = self.rows[-1]
        if total_ml <= v0:
            return None
        return (ph - p0) / (total_ml - v0)

    def add(self, total_ml: float, ph: float) -> float | None:
        """Append a row; returns its slope from the row before (``slope_to``)."""
        slope = self.slope_to(total_ml, ph)
        self.rows.append((float(total_ml), float(ph)))
        return slope


def _check_curve(volumes_ml, ph) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(volumes_ml, dtype=float)
    p = np.asarray(ph, dtype=float)
    if v.ndim != 1 or v.shape != p.shape:
        raise ValueError(f"volumes and pH must be 1-D of the same length, got {v.shape} and {p.shape}")
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(p))):
        raise ValueError("volumes and pH must be finite")
    if np.any(np.diff(v) <= 0):
        raise ValueError("volumes must increase strictly from one addition to the next")
    return v, p


def ph_first_derivative(volumes_ml: ArrayLike, ph: ArrayLike) -> np.ndarray:
    """dpH/dV (pH per mL) at every addition: central differences inside, one-sided at the ends.

    Uses second-order differences for uneven spacing (``numpy.gradient``). Needs 2 points.
    """
    v, p = _check_curve(volumes_ml, ph)
    if len(v) < 2:
        raise ValueError("the derivative needs at least two additions")
    return np.gradient(p, v)


def _prominences(values: np.ndarray, peaks: list[int]) -> list[float]:
    out = []
    for i in peaks:
        left = values[: i + 1][::-1]
        higher = np.nonzero(left > values[i])[0]
        left_min = left[: higher[0]].min() if len(higher) else left.min()
        right = values[i:]
        higher = np.nonzero(right > values[i])[0]
        right_min = right[: higher[0]].min() if len(higher) else right.min()
        out.append(values[i] - max(left_min, right_min))
    return out


def find_inflections(
    volumes_ml: ArrayLike,
    ph: ArrayLike,
    min_prominence_fraction: float = 0.2,
) -> list[Inflection]:
    """The maxima of dpH/dV of a titration curve, in order of volume.

    A maximum counts when its prominence is at least ``min_prominence_fraction`` times the
    steepest slope of the curve, which keeps the probe's noise on a flat buffer from counting.
    A maximum on the first or last interval counts too (the paper's first inflection comes
    "immediately"). Needs at least three additions; a curve with no rise gives ``[]``.
    """
    v, p = _check_curve(volumes_ml, ph)
    if len(v) < 3:
        raise ValueError("finding inflections needs at least three additions")
    slopes = np.diff(p) / np.diff(v)
    mids = 0.5 * (v[1:] + v[:-1])
    steepest = slopes.max()
    if steepest <= 0:
        return []
    padded = np.concatenate([[-np.inf], slopes, [-np.inf]])
    peaks = [i for i in range(len(slopes)) if padded[i + 1] > padded[i] and padded[i + 1] >= padded[i + 2]]
    prominences = _prominences(np.concatenate([[slopes.min()], slopes, [slopes.min()]]), [i + 1 for i in peaks])
    found = []
    for i, prominence in zip(peaks, prominences):
        if prominence < min_prominence_fraction * steepest or slopes[i] <= 0:
            continue
        volume = mids[i]
        if 0 < i < len(slopes) - 1:
            y0, y1, y2 = slopes[i - 1], slopes[i], slopes[i + 1]
            curvature = y0 - 2.0 * y1 + y2
            if curvature < 0:
                offset = 0.5 * (y0 - y2) / curvature  # in units of neighbouring midpoints
                step = (mids[i + 1] - mids[i - 1]) / 2.0
                volume = mids[i] + float(np.clip(offset, -0.5, 0.5)) * step
        found.append(Inflection(float(volume), float(np.interp(volume, v, p)), float(slopes[i])))
    return found
