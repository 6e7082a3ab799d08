"""The sums behind :func:`rattlejax.member_statistics`, accumulated one sample at a time: the part every engine's
statistics observer shares (the affine engines' for Eq. 7, :mod:`rattlejax._ensembles.affine_statistics`; the
driveline engine's for Eq. 3, :mod:`rattlejax._ensembles.driveline_statistics`).

An observer computes the mesh deflection ``d`` and force ``f`` of its model at a sample and calls
:func:`accumulate`: minima, maxima, sums and sums of squares of both, impacts and losses as transitions between
consecutive samples (the first sample compared with a virtual previous one in drive contact, as
``member_statistics`` does), samples in the gap and on the back flank, and the states at the cycle starts
(Poincare samples). :func:`outputs` turns the sums into the statistics dictionary.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np


#: take the extremes and contacts between samples too (:func:`accumulate`); a module switch, read when a run is
#: traced, so that ``benchmarks/peak_sampling.py`` can measure what it changes (in a process of its own)
BETWEEN_SAMPLES = True


def init_sums(b: int, n_poincare: int, n_state: int) -> dict:
    """Empty sums for ``b`` members; ``poincare`` ``(max(n_poincare, 1), b, n_state)`` (NaN until sampled)."""
    z = jnp.zeros(b)
    return dict(dmin=z + jnp.inf, dmax=z - jnp.inf, dsum=z, dsq=z, fmin=z + jnp.inf, fmax=z - jnp.inf, fsum=z,
                fsq=z, losses=z, impacts=z, back=z, ngap=z, nback=z, prev_drive=jnp.ones(b, bool),
                prev_back=jnp.zeros(b, bool), finite=jnp.ones(b, bool),
                poincare=jnp.full((max(n_poincare, 1), b, n_state), jnp.nan),
                px=z, pr=z, pe=z, pcount=jnp.zeros(b, bool))


def hermite(s, x0, v0, x1, v1):
    """The cubic Hermite interpolant at the fraction ``s`` of an interval: end values ``x0``, ``x1``, end rates
    times the interval's length ``v0``, ``v1`` (broadcasting: states with a trailing axis take ``s[..., None]``)."""
    return ((2 * s - 3) * s * s + 1) * x0 + ((s - 2) * s + 1) * s * v0 + (3 - 2 * s) * s * s * x1 + (s - 1) * s * s * v1


def stiffness_between(stiffness, index, h, spc: int):
    """``k_at(s)`` of :func:`accumulate` for an observer called at sample ``index`` of a run that starts at
    ``t = 0`` at sample 0, ``h`` apart (``spc`` per mesh period): the stiffness kernel at ``(index - 1 + s) h``."""
    return lambda s: stiffness((index - 1 + s) * h, h * spc)


def hermite_extremes(x0, r0, x1, r1, h):
    """The interior extremes of the cubic Hermite interpolant of ``x`` over one sample interval of length ``h``
    (values ``x0``, ``x1`` and rates ``r0``, ``r1`` at its ends; arrays of one shape): ``[(s, x(s), valid)] * 2``
    at the roots ``0 < s < 1`` of its derivative (``s`` in units of the interval; ``valid`` False where a root is
    complex or outside). On a pure sinusoid the interpolant's extreme is within 0.3 % of the true one at six samples
    per period, 1.5 % at four, 4.7 % at three (the larger end alone: 13 %, 28 %, 49 %)."""
    v0, v1 = r0 * h, r1 * h
    a = 6.0 * (x0 - x1) + 3.0 * (v0 + v1)  # p'(s) = a s^2 + b s + c
    b = -6.0 * (x0 - x1) - 4.0 * v0 - 2.0 * v1
    c = v0
    disc = b * b - 4.0 * a * c
    sq = jnp.sqrt(jnp.where(disc >= 0, disc, 0.0))
    q = -0.5 * (b + jnp.where(b >= 0, sq, -sq))  # the stable pair of roots q / a and c / q
    roots = (jnp.where(a != 0, q / jnp.where(a != 0, a, 1.0), jnp.inf),
             jnp.where(q != 0, c / jnp.where(q != 0, q, 1.0), jnp.inf))
    out = []
    for s in roots:
        valid = (disc >= 0) & (s > 0) & (s < 1)
        s = jnp.where(valid, s, 0.5)
        out.append((s, hermite(s, x0, v0, x1, v1), valid))
    return out


def accumulate(acc: dict, d, f, gap, state, count, index, *, start: int, spc: int, n_poincare: int,
               between=None, is_sample=None) -> dict:
    """``acc`` with the sample ``(d, f)`` of every member added where ``count`` (scalar bool: the sample is in the
    window). ``d`` deflection, ``f`` force ``(B,)``; ``gap`` the backlash ``(B,)`` (back contact is ``d < -gap``);
    ``state`` ``(B, n_state)``; ``index`` the global sample index (``start`` the window's first; a multiple of
    ``spc`` past it is a cycle start, kept in ``poincare``).

    ``between``: ``(x, rate, e, k_at, h, elastic)`` to look between samples as well: the continuous part ``x`` of
    the deflection (``d = x + e``, ``e`` constant over a cycle and jumping at cycle starts: the interval from the
    previous sample takes that sample's ``e``), its rate, ``k_at(s)`` the stiffness factor at the fraction ``s``
    of the interval from the previous sample, the sample spacing ``h`` and ``elastic(d, k)``, the elastic mesh
    force. Over every interval
    of the window whose ends are in one branch (drive contact, gap, back contact), the deflection's interior
    extremes (:func:`hermite_extremes`) enter its minima and maxima, the force there (where the deflection's rate
    is zero, so the damping force is too: the elastic force) enters the force's, and a contact entered and left
    between two samples in the gap (or left and re-entered between two in contact) counts as an impact and a loss.
    Why: the samples are ``SAMPLES_PER_CYCLE`` per mesh cycle, about three per period of the contact oscillation
    in the paper's case (mesh cycle 53.8 t*, contact period 5.3 t*), and the largest sample read a peak force 12 %
    low on the zeta = 0.05 orbit (1.4 % with this) and 6.1 % low on average (14 % at worst) on the paper's chaotic
    Fig. 4 members (3.6 % and 5.3 % with this; against 1024 samples per cycle, ``benchmarks/peak_sampling.py``,
    ``tests/test_ensemble_peaks.py``). What is left is in the intervals with a branch change. Across a branch change the flow is another one on each side and the cubic
    through the ends overshoots (a contact entered fast is left within a fraction of the interval: +59 % on one
    peak), so those intervals keep their samples only. Sums, means and RMS stay those of the samples.
    ``is_sample`` (scalar bool; default ``count``): this call is at a sample (an observer called at every step end
    passes its sample flag), the next interval's start."""
    drive = d > 0
    back = d < -gap
    contact = drive | back
    w = count.astype(d.dtype)
    sel = lambda new, old: jnp.where(count, new, old)  # noqa: E731
    dmin, dmax = jnp.minimum(acc["dmin"], d), jnp.maximum(acc["dmax"], d)
    fmin, fmax = jnp.minimum(acc["fmin"], f), jnp.maximum(acc["fmax"], f)
    losses = acc["prev_drive"] & ~drive
    impacts = ~acc["prev_drive"] & drive
    back_impacts = ~acc["prev_back"] & back
    extra = {}
    if between is not None and BETWEEN_SAMPLES:
        x, rate, e, k_at, h, elastic = between
        prev_drive, prev_back = acc["prev_drive"], acc["prev_back"]
        both = count & acc["pcount"] & (prev_drive == drive) & (prev_back == back)
        hi, lo = jnp.full_like(d, -jnp.inf), jnp.full_like(d, jnp.inf)
        for s, xs, valid in hermite_extremes(acc["px"], acc["pr"], x, rate, h):
            ok = both & valid
            di = xs + acc["pe"]
            fi = elastic(di, k_at(s))
            hi, lo = jnp.where(ok, jnp.maximum(hi, di), hi), jnp.where(ok, jnp.minimum(lo, di), lo)
            # an extreme in another branch than the ends (a brief contact or separation) is counted below, but
            # its value is the cubic of the ends' flow, which the other branch's flow would have stopped
            ok = ok & ((di > 0) == drive) & ((di < -gap) == back)
            dmin, dmax = jnp.where(ok, jnp.minimum(dmin, di), dmin), jnp.where(ok, jnp.maximum(dmax, di), dmax)
            fmin, fmax = jnp.where(ok, jnp.minimum(fmin, fi), fmin), jnp.where(ok, jnp.maximum(fmax, fi), fmax)
        brief = (~prev_drive & ~drive & (hi > 0)) | (prev_drive & drive & (lo <= 0))
        losses, impacts = losses | brief, impacts | brief
        back_impacts = back_impacts | (~prev_back & ~back & (lo < -gap)) | (prev_back & back & (hi >= -gap))
        at = count if is_sample is None else is_sample
        keep = lambda new, old: jnp.where(at, jnp.broadcast_to(new, d.shape), old)  # noqa: E731
        extra = dict(px=keep(x, acc["px"]), pr=keep(rate, acc["pr"]), pe=keep(e, acc["pe"]),
                     pcount=keep(count, acc["pcount"]))
    out = dict(
        dmin=sel(dmin, acc["dmin"]), dmax=sel(dmax, acc["dmax"]),
        dsum=acc["dsum"] + w * d, dsq=acc["dsq"] + w * d * d,
        fmin=sel(fmin, acc["fmin"]), fmax=sel(fmax, acc["fmax"]),
        fsum=acc["fsum"] + w * f, fsq=acc["fsq"] + w * f * f,
        losses=acc["losses"] + w * losses, impacts=acc["impacts"] + w * impacts,
        back=acc["back"] + w * back_impacts, ngap=acc["ngap"] + w * (~contact),
        nback=acc["nback"] + w * back,
        prev_drive=sel(drive, acc["prev_drive"]), prev_back=sel(back, acc["prev_back"]),
        finite=acc["finite"] & (~count | jnp.all(jnp.isfinite(state), axis=-1)),
        poincare=acc["poincare"],
        px=acc["px"], pr=acc["pr"], pe=acc["pe"], pcount=acc["pcount"],
    )
    out.update(extra)
    if n_poincare:
        m = index - start
        slot = jnp.where(count & (m % spc == 0), m // spc, n_poincare)  # out of range: dropped
        out["poincare"] = acc["poincare"].at[slot].set(state, mode="drop")
    return out


def outputs(acc: dict, code, n_samples: int, n_poincare: int, *, result_base: int, nonfinite: int,
            counters: dict | None = None) -> dict:
    """The statistics dictionary (``STAT_NAMES``, ``result``, ``finite``, ``poincare`` ``(B, n_poincare, n_state)``)
    from the sums and the engine's per-member bit flags ``code`` (``result = result_base + code`` where
    ``code != 0``; ``nonfinite`` the engine's non-finite flag), plus the engine's per-member ``counters``
    (name -> ``(B,)`` integer counts over the whole run, transient included; see ``ENGINE_COUNTERS``)."""
    code = np.asarray(code)
    n = float(n_samples)
    a = {k: np.asarray(v) for k, v in acc.items()}
    out = {
        "deflection_min": a["dmin"], "deflection_max": a["dmax"], "deflection_mean": a["dsum"] / n,
        "deflection_rms": np.sqrt(a["dsq"] / n), "force_min": a["fmin"], "force_max": a["fmax"],
        "force_mean": a["fsum"] / n, "force_rms": np.sqrt(a["fsq"] / n),
        "drive_losses": a["losses"], "drive_impacts": a["impacts"], "back_impacts": a["back"],
        "fraction_gap": a["ngap"] / n, "fraction_back": a["nback"] / n,
        "result": np.where(code != 0, result_base + code, 0).astype(np.int32),
        "finite": a["finite"] & ((code & nonfinite) == 0),
    }
    for name, value in (counters or {}).items():
        out[name] = np.asarray(value).astype(np.int64)
    if n_poincare:
        out["poincare"] = np.moveaxis(a["poincare"], 1, 0)
    return out


def run_padded(models, idx, width: int, fn, out: dict, *, on_group=None) -> None:
    """``fn(batch)`` (a dict of host arrays ``(width, ...)``) for the members ``idx`` of the stacked ``models`` in
    batches of ``width``, the last padded with copies of its last member (one compiled shape per run); the
    results are written into ``out[key][idx]`` (arrays created ``(B, ...)`` on first use) and ``on_group`` is told
    each batch's member count."""
    b = int(jax.tree_util.tree_leaves(models)[0].shape[0])
    for lo in range(0, idx.size, width):
        part = idx[lo : lo + width]
        padded = jnp.asarray(np.concatenate([part, np.full(width - part.size, part[-1])]))
        res = fn(jax.tree_util.tree_map(lambda x: x[padded] if eqx.is_array(x) else x, models))
        for k, v in res.items():
            if k not in out:
                out[k] = np.zeros((b,) + v.shape[1:], dtype=v.dtype)
            out[k][part] = v[: part.size]
        if on_group is not None:
            on_group(int(part.size))


def flag_message(code: int, engine: str, messages: dict) -> str:
    """The reason of an engine's bit flags ``code``: the ``messages`` of the set bits, joined."""
    parts = [f"{engine} engine: {text}" for bit, text in messages.items() if code & bit]
    return "; ".join(parts) or f"{engine} engine code {code}"


__all__ = ["accumulate", "flag_message", "hermite", "hermite_extremes", "init_sums", "outputs", "run_padded",
           "stiffness_between"]
