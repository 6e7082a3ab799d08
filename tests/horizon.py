"""Runs of another length: counting jax traces (``jax.monitoring``'s trace-duration event, one per function traced
for compilation; a run that reuses its compiled program traces nothing), and the split of an averaging window."""

import contextlib

import numpy as np
from jax import monitoring

_TRACE_EVENT = "/jax/core/compile/jaxpr_trace_duration"
_ACTIVE: list[list[str]] = []


def _listen(name, duration, **kwargs):
    if _ACTIVE and name == _TRACE_EVENT:
        _ACTIVE[-1].append(kwargs.get("fun_name", ""))


monitoring.register_event_duration_secs_listener(_listen)


@contextlib.contextmanager
def count_traces():
    """``with count_traces() as traces: ...``; ``traces`` lists the names of the functions traced inside."""
    events: list[str] = []
    _ACTIVE.append(events)
    try:
        yield events
    finally:
        _ACTIVE.pop()


def assert_window_split(first, second, both, rtol=1e-10):
    """``both`` averaged the samples of ``first``'s window and then ``second``'s (equal sample counts, one
    continuous run): its means and mean squares are the halves' averages, its extremes theirs, and its transition
    counts their sums up to the one transition that straddles the boundary (a window's first sample has no
    predecessor in it)."""
    # datasets of run_ensemble or the chunk layer's dictionaries
    a, b, c = ({k: np.asarray(ds[k], dtype=float) for k in getattr(ds, "data_vars", ds) if k != "poincare"}
               for ds in (first, second, both))
    for q in ("deflection", "force"):
        np.testing.assert_allclose(c[q + "_mean"], (a[q + "_mean"] + b[q + "_mean"]) / 2, rtol=rtol,
                                   atol=rtol * np.abs(c[q + "_rms"]).max())
        np.testing.assert_allclose(c[q + "_rms"] ** 2, (a[q + "_rms"] ** 2 + b[q + "_rms"] ** 2) / 2, rtol=rtol)
        np.testing.assert_array_equal(c[q + "_min"], np.minimum(a[q + "_min"], b[q + "_min"]))
        np.testing.assert_array_equal(c[q + "_max"], np.maximum(a[q + "_max"], b[q + "_max"]))
    for k in ("fraction_gap", "fraction_back"):
        np.testing.assert_allclose(c[k], (a[k] + b[k]) / 2, rtol=0, atol=1e-12)
    for k in ("drive_impacts", "drive_losses", "back_impacts"):
        assert np.all(np.abs(c[k] - (a[k] + b[k])) <= 1), k
    assert np.any(c["drive_impacts"] > 0)  # the members rattle: the counts mean something
