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


def init_sums(b: int, n_poincare: int, n_state: int) -> dict:
    """Empty sums for ``b`` members; ``poincare`` ``(max(n_poincare, 1), b, n_state)`` (NaN until sampled)."""
    z = jnp.zeros(b)
    return dict(dmin=z + jnp.inf, dmax=z - jnp.inf, dsum=z, dsq=z, fmin=z + jnp.inf, fmax=z - jnp.inf, fsum=z,
                fsq=z, losses=z, impacts=z, back=z, ngap=z, nback=z, prev_drive=jnp.ones(b, bool),
                prev_back=jnp.zeros(b, bool), finite=jnp.ones(b, bool),
                poincare=jnp.full((max(n_poincare, 1), b, n_state), jnp.nan))


def accumulate(acc: dict, d, f, gap, state, count, index, *, start: int, spc: int, n_poincare: int) -> dict:
    """``acc`` with the sample ``(d, f)`` of every member added where ``count`` (scalar bool: the sample is in the
    window). ``d`` deflection, ``f`` force ``(B,)``; ``gap`` the backlash ``(B,)`` (back contact is ``d < -gap``);
    ``state`` ``(B, n_state)``; ``index`` the global sample index (``start`` the window's first; a multiple of
    ``spc`` past it is a cycle start, kept in ``poincare``)."""
    drive = d > 0
    back = d < -gap
    contact = drive | back
    w = count.astype(d.dtype)
    sel = lambda new, old: jnp.where(count, new, old)  # noqa: E731
    out = dict(
        dmin=sel(jnp.minimum(acc["dmin"], d), acc["dmin"]), dmax=sel(jnp.maximum(acc["dmax"], d), acc["dmax"]),
        dsum=acc["dsum"] + w * d, dsq=acc["dsq"] + w * d * d,
        fmin=sel(jnp.minimum(acc["fmin"], f), acc["fmin"]), fmax=sel(jnp.maximum(acc["fmax"], f), acc["fmax"]),
        fsum=acc["fsum"] + w * f, fsq=acc["fsq"] + w * f * f,
        losses=acc["losses"] + w * (acc["prev_drive"] & ~drive), impacts=acc["impacts"] + w * (~acc["prev_drive"] & drive),
        back=acc["back"] + w * (~acc["prev_back"] & back), ngap=acc["ngap"] + w * (~contact),
        nback=acc["nback"] + w * back,
        prev_drive=sel(drive, acc["prev_drive"]), prev_back=sel(back, acc["prev_back"]),
        finite=acc["finite"] & (~count | jnp.all(jnp.isfinite(state), axis=-1)),
        poincare=acc["poincare"],
    )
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


__all__ = ["accumulate", "flag_message", "init_sums", "outputs", "run_padded"]
