"""The controllers' output timing of a plant (``pneuarm.params.TimingParams``): outputs that
act some controller periods and fast ticks after the measurement they used, with jitter and
lost (overrun) steps. In the ideal loop an output acts in the tick it was computed.

The queue is a record of arrays and its two functions are numba's ``register_jitable``:
plain Python in the loop's Python ticks, machine code in the compiled ones
(pneuarm.sim.compiled), on the same queue and random stream.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba.extending import register_jitable

# OutputQueue.par: the delay in controller periods and in fast ticks, the jitter (ticks) and
Q_PERIODS, Q_TICKS, Q_JITTER, Q_OVERRUN = range(4)  # the probability of an overrun


class OutputQueue(NamedTuple):
    """Each axis's controller outputs, queued until they act (``ClosedLoop.head`` schedules
    each step's output, ``tail`` releases those due before the axis's input).

    ``f_new`` holds the piston force reference each step computed; ``release_outputs`` moves
    the due ones into the loop's acting ``f_ref`` and command ``cmd_use``; ``overruns``
    counts the lost ones. Per axis its pending outputs (when they act, the tick they were
    computed at, the command, the force reference), ``count`` of them, in order.
    """

    par: np.ndarray
    divs: np.ndarray
    f_new: np.ndarray
    cmd_use: np.ndarray
    at: np.ndarray
    src: np.ndarray
    cmd: np.ndarray
    f: np.ndarray
    count: np.ndarray
    last_src: np.ndarray
    overruns: np.ndarray


def output_queue(plant, divs: list[int]) -> OutputQueue | None:
    """The queue of ``plant.timing``, or None for the ideal loop (no delay of any kind)."""
    t = getattr(plant, "timing", None)
    if t is None or not (t.control_delay_periods or t.delay_ticks or t.jitter_ticks
                         or t.overrun_probability):
        return None
    n = len(divs)
    # the most outputs pending at once: those of the delay's span, and the one arriving
    cap = t.control_delay_periods + (t.delay_ticks + t.jitter_ticks) // min(divs) + 3
    par = np.array([t.control_delay_periods, t.delay_ticks, t.jitter_ticks,
                    t.overrun_probability], float)
    return OutputQueue(par, np.array(divs, np.int64), np.full(n, math.nan), np.zeros(n),
                       np.zeros((n, cap), np.int64), np.zeros((n, cap), np.int64),
                       np.zeros((n, cap)), np.zeros((n, cap)), np.zeros(n, np.int64),
                       np.full(n, -1, np.int64), np.zeros(n, np.int64))


@register_jitable
def schedule_output(q, rng, j, i, cmd) -> None:
    """Axis ``j``'s output of tick ``i`` (its command and ``f_new[j]``) into its queue; its
    random stream ``rng`` draws the overrun, then the jitter."""
    p_overrun, jitter = q.par[Q_OVERRUN], int(q.par[Q_JITTER])
    if p_overrun and rng.random() < p_overrun:
        q.overruns[j] += 1  # the step's output is lost, the previous one held
        return
    at = i + int(q.par[Q_PERIODS]) * q.divs[j] + int(q.par[Q_TICKS])
    if jitter:
        at += int(rng.integers(0, jitter + 1))
    if q.last_src[j] < 0:  # the first output acts at once (a controller already running)
        at = i
    k = q.count[j]
    if k == q.at.shape[1]:
        raise RuntimeError("output queue overflow")  # by construction of its capacity: never
    q.at[j, k], q.src[j, k], q.cmd[j, k], q.f[j, k] = at, i, cmd, q.f_new[j]
    q.count[j] = k + 1


@register_jitable
def release_outputs(q, j, i, f_ref) -> None:
    """Axis ``j``'s outputs due at tick ``i`` act: the newest into ``cmd_use[j]`` and
    ``f_ref[j]`` (a newer output wins over a late older one); the others keep their order."""
    keep = 0
    for k in range(q.count[j]):
        if q.at[j, k] <= i:
            if q.src[j, k] > q.last_src[j]:
                q.last_src[j] = q.src[j, k]
                q.cmd_use[j], f_ref[j] = q.cmd[j, k], q.f[j, k]
        else:
            q.at[j, keep], q.src[j, keep] = q.at[j, k], q.src[j, k]
            q.cmd[j, keep], q.f[j, keep] = q.cmd[j, k], q.f[j, k]
            keep += 1
    q.count[j] = keep
