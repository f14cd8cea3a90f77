"""The ranges of the physical inputs cosim computes with.

Every bound here is far outside what a fixed-wing formation can mean, and well inside what the arithmetic
survives: a gain of 1e300 overflows the spectral bounds, a delay of 1e300 s turns the LMIs' matrices into
NaN, a position of 1e308 m overflows a distance. Inputs beyond them are refused where they enter (the
scenario's fields and the command line's options), naming the field, the value and this range, instead of
failing later inside the solvers.
"""

from __future__ import annotations

import math
from typing import Any

from cosim.errors import InputError

#: Control gains alpha and gamma and edge weights (1/s^2, 1/s, dimensionless): the paper's gains are near 1,
#: 1e6 is a loop a thousand times faster than any airframe, and 1e-6 one that takes weeks to act.
GAIN_MIN = 1e-6
GAIN_MAX = 1e6
#: Delays, jitter and timeouts (s): an hour is far beyond any link a formation flies over.
DELAY_MAX_S = 3600.0
#: Times and durations (s): about 11.6 days of simulated time.
TIME_MAX_S = 1e6
#: Positions, offsets and distances (m), about the Earth's radius: further than that there is no local frame.
POSITION_MAX_M = 1e7
#: Speeds (m/s): three times the speed of sound at sea level.
SPEED_MAX_MPS = 1e3
#: Accelerations (m/s^2): about 100 g.
ACCELERATION_MAX_MPS2 = 1e3
#: Rates (Hz): the FDM, the law, the network and the output.
RATE_MAX_HZ = 1e5


def check_range(field: str, value: Any, low: float, high: float, unit: str, *, low_open: bool = False,
                high_open: bool = False) -> float:
    """``value`` as a float if it is finite and in [low, high] (either end left out with ``low_open`` or
    ``high_open``), else an :class:`InputError` on ``field`` that gives the range in ``unit``."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = math.nan
    inside = math.isfinite(x) and (x > low if low_open else x >= low) and (x < high if high_open else x <= high)
    if not inside:
        if math.isinf(high):  # no upper end: "in [0, inf]" beside "finite" read as a contradiction
            span = f"{'>' if low_open else '>='} {low:g}"
        else:
            span = f"in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
        raise InputError(field, value, f"must be a finite number {span} {unit}".rstrip())
    return x
