"""Synthetic recordings of the SPEC §1 first-order plant, shared by the identification tests."""

import numpy as np

from pms_ident.identification import segment_span, simulate_first_order

K, TAU = 168.29, 0.01017  # rad/s per V, s: SPEC §1 first-order approximation
DT = 1e-3                 # s, the lab's 1 kHz sample rate


def held_input(segments):
    """Return t [s] on the DT grid over ``segments`` and u [V] (command t[k-1] held into u[k])."""
    start = segments[0].start
    t = start + DT * np.arange(round((segments[-1].end - start) / DT) + 1)
    u = np.zeros(t.size)
    for segment in segments:
        span = segment_span(t=t, start=segment.start, end=segment.end)
        u[span] = segment.command(t[span.start - 1:span.stop - 1])
    return t, u


def record(segments, *, k=K, tau=TAU, delay=0.0, noise=0.0, seed=0):
    """t, u (see :func:`held_input`) and y of the first-order plant plus noise."""
    t, u = held_input(segments)
    y = simulate_first_order(t=t, u=u, k=k, tau=tau, delay=delay)
    return t, u, y + np.random.default_rng(seed).normal(0.0, noise, t.size)
