"""The ten operating points every benchmark test runs at (§4.3.2).

An operating point is the bias and amplitude of the test's sinusoid, chirp or disturbance
reference: small and large amplitudes, with biases at the centre of the stroke and towards
both extremes. They are fractions of the plant's usable position range, so the same ten points
serve the 1-DoF testbed (0...0.044 m) and a joint of the arm.

The thesis gives no values; the grid below is assumed: biases at 15, 30, 50, 70 and 85 % of the
range, each with a small amplitude (5 % of the range, about 2.2 mm on the testbed) and the
largest amplitude that keeps bias +- amplitude at least 5 % inside the range (capped at 35 %).
"""

from __future__ import annotations

from dataclasses import dataclass

EDGE_MARGIN_FRAC = 0.05  # assumed: keep references 5 % of the range away from the end stops
SMALL_AMPLITUDE_FRAC = 0.05  # assumed
LARGE_AMPLITUDE_CAP_FRAC = 0.35  # assumed: bias 50 % +- 35 % spans 15...85 % of the range
BIASES_FRAC = (0.5, 0.3, 0.7, 0.15, 0.85)  # assumed: centre, then towards the extremes


@dataclass(frozen=True)
class OperatingPoint:
    """Bias and amplitude as fractions of the usable range [x_min, x_max]."""

    index: int
    name: str
    bias_frac: float
    amplitude_frac: float

    def bias(self, x_min: float, x_max: float) -> float:
        """Bias in plant units (m on the testbed)."""
        return x_min + self.bias_frac * (x_max - x_min)

    def amplitude(self, x_min: float, x_max: float) -> float:
        """Amplitude in plant units."""
        return self.amplitude_frac * (x_max - x_min)


def _grid() -> tuple[OperatingPoint, ...]:
    points = []
    for bias in BIASES_FRAC:
        large = min(LARGE_AMPLITUDE_CAP_FRAC, bias - EDGE_MARGIN_FRAC, 1 - EDGE_MARGIN_FRAC - bias)
        for size, amp in (("small", SMALL_AMPLITUDE_FRAC), ("large", round(large, 6))):
            where = "centre" if bias == 0.5 else f"bias{round(100 * bias)}"
            points.append(OperatingPoint(len(points), f"{where}-{size}", bias, amp))
    return tuple(points)


OPERATING_POINTS: tuple[OperatingPoint, ...] = _grid()
DEFAULT_OPERATING_POINT = 1  # centre-large: bias 50 %, amplitude 35 % of the range


def operating_point(key: int | str | OperatingPoint) -> OperatingPoint:
    """Look an operating point up by index (0-9) or name (e.g. ``"centre-large"``)."""
    if isinstance(key, OperatingPoint):
        return key
    if isinstance(key, str) and key.strip().lstrip("-").isdigit():
        key = int(key)
    if isinstance(key, int) and not isinstance(key, bool):
        if 0 <= key < len(OPERATING_POINTS):
            return OPERATING_POINTS[key]
    else:
        for op in OPERATING_POINTS:
            if op.name == key:
                return op
    raise ValueError(f"operating point {key!r}: must be an index 0-{len(OPERATING_POINTS) - 1} "
                     f"or one of {[op.name for op in OPERATING_POINTS]}")
