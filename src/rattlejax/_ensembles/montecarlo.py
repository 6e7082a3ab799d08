"""Monte Carlo over Gaussian pitch deviations: an ISO 1328 class in, statistics with confidence intervals out."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np

from .ensemble import PitchSampler, run_ensemble
from .._analysis.plots import plot_distributions
from .estimators import exceedance, mean_ci, quantile_ci, quantile_ci_min_n, wilson_ci
from .._kernels.iso1328 import DEFAULT_SIGMAS_PER_TOLERANCE, ISO1328_EDITION, pitch_sigma
from .._validation import check_int, check_positive

QUANTILES = (0.05, 0.5, 0.95, 0.99)


def iso_pitch_sampler(grade: int, gear, *, length_unit: float, sigmas_per_tolerance: float = DEFAULT_SIGMAS_PER_TOLERANCE,
                      remove_mean: bool = True, antithetic: bool = False) -> PitchSampler:
    """Gaussian pitch deviations for an ISO 1328-1:2013 flank tolerance class.

    Each gear's standard deviation is ``f_pT / sigmas_per_tolerance`` (:func:`rattlejax.single_pitch_tolerance`
    at the gear's reference diameter and the module), projected on the line of action (``cos alpha``, the
    models' displacement direction) and expressed in the model's length unit.

    Args:
        grade: ISO 1328 class 1-11.
        gear: :class:`rattlejax.SpurGearPair` (module, tooth counts, reference diameters, pressure angle).
        length_unit: metres per model length unit: ``x_st = P_N / k_gl`` for Eq. 7 (6e-6 m for the default
            data, ``rattlejax.DEFAULT_NOMINAL_LOAD / 1e8``), 1.0 for Eq. 1, 3 and 6 (SI).
        remove_mean: subtract each gear's sample mean (the cumulative pitch deviation closes over a revolution).
        antithetic: draw antithetic pairs (see :class:`rattlejax.PitchSampler`).
    """
    from .._kernels.geometry import SpurGearPair

    if not isinstance(gear, SpurGearPair):
        raise ValueError(f"gear = {type(gear).__name__}: expected a rattlejax.SpurGearPair (e.g. "
                         "rattlejax.default_gear_pair())")
    check_positive("length_unit", length_unit, unit="m")
    m_mm = gear.module * 1e3
    project = math.cos(gear.pressure_angle) * 1e-6 / length_unit
    s1 = pitch_sigma(grade, m_mm, 2e3 * gear.reference_radius1, sigmas_per_tolerance=sigmas_per_tolerance) * project
    s2 = pitch_sigma(grade, m_mm, 2e3 * gear.reference_radius2, sigmas_per_tolerance=sigmas_per_tolerance) * project
    return PitchSampler("gaussian", s1, s2, gear.z2, remove_mean=remove_mean, antithetic=antithetic)


def member_quantities(ds) -> dict[str, np.ndarray]:
    """Per-member Monte Carlo quantities from an ensemble dataset (flattened over its members):

    - ``peak_force``: ``max |F|`` over the window (model force units; the ensembles' extremes, taken at 32 samples
      per mesh cycle and between them: a few per cent low on the paper's chaotic members, ``STAT_MEANINGS``);
    - ``rattle_intensity``: RMS of the alternating mesh force ``sqrt(F_rms^2 - F_mean^2)``;
    - ``impact_rate``: drive-side impacts (contact re-established) per mesh cycle;
    - ``double_sided``: 1 where the back flank was hit at least once, else 0.

    Failed members are NaN (left out of every estimate; counted in the report)."""
    f_max = np.asarray(ds.force_max).reshape(-1)
    f_min = np.asarray(ds.force_min).reshape(-1)
    rms, mean = np.asarray(ds.force_rms).reshape(-1), np.asarray(ds.force_mean).reshape(-1)
    settings = json.loads(ds.attrs["settings"])
    cycles = settings["n_segments"] * settings["cycles_per_segment"]
    back = np.asarray(ds.back_impacts).reshape(-1)
    return {
        "peak_force": np.maximum(np.abs(f_max), np.abs(f_min)),
        "rattle_intensity": np.sqrt(np.maximum(rms**2 - mean**2, 0.0)),
        "impact_rate": np.asarray(ds.drive_impacts).reshape(-1) / cycles,
        "double_sided": np.where(np.isfinite(back), (back > 0).astype(float), np.nan),
    }


@dataclasses.dataclass
class MonteCarloReport:
    """Statistics of a Monte Carlo run with confidence intervals (see :mod:`rattlejax._ensembles.estimators`).

    Attributes:
        dataset: the ensemble's ``xarray.Dataset`` (dimension ``realisation``).
        quantities: per-member arrays (:func:`member_quantities`).
        sampler: the :class:`rattlejax.PitchSampler`; level: confidence level.
    """

    dataset: object
    quantities: dict
    sampler: PitchSampler
    level: float = 0.95
    info: dict = dataclasses.field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(next(iter(self.quantities.values())).size)

    @property
    def failed(self) -> int:
        return int(np.sum(~np.isfinite(self.quantities["peak_force"])))

    def estimates(self, n: int | None = None) -> dict:
        """Estimates from the first ``n`` members (default all): mean with CI for each quantity, quantiles
        with CIs for the continuous ones, and the probability of double-sided impacts (Wilson).

        The intervals assume independent samples. Antithetic pairs are not: the mean's interval treats each pair's
        mean as one sample, and the quantile and probability intervals are taken over the first member of each pair
        (independent draws of the same distribution; the estimates themselves use every member). A quantile bound
        the sample is too small for is NaN, with a ``ci_note`` saying how many independent draws it needs."""
        n = self.n if n is None else n
        anti = self.sampler.antithetic
        draws = "antithetic pairs" if anti else "members"
        out = {}
        for name, x in self.quantities.items():
            x = x[:n]
            indep = x[0::2] if anti else x  # the first of each pair: independent draws
            if name == "double_sided":
                ok, oki = np.isfinite(x), np.isfinite(indep)
                _, lo, hi = wilson_ci(int(indep[oki].sum()), int(oki.sum()), self.level)
                p = float(x[ok].mean()) if ok.any() else np.nan
                out["p_double_sided"] = {"estimate": p, "ci": [lo, hi]}
                continue
            m, lo, hi = mean_ci(x, self.level, antithetic=anti)
            entry = {"mean": m, "mean_ci": [lo, hi]}
            k = int(np.isfinite(indep).sum())
            for q in QUANTILES:
                v, ql, qh = quantile_ci(indep, q, self.level)
                if anti:  # the estimate from every member, the interval from the independent draws
                    fin = x[np.isfinite(x)]
                    v = float(np.quantile(fin, q)) if fin.size else np.nan
                entry[f"q{q:g}"] = {"estimate": v, "ci": [ql, qh]}
                need = quantile_ci_min_n(q, self.level)
                if k < need:  # a NaN bound is not a failure: say what it takes
                    entry[f"q{q:g}"]["ci_note"] = (f"a distribution-free {self.level:.0%} interval of the {q:g} "
                                                   f"quantile needs n >= {need} {draws} (here {k})")
            out[name] = entry
        return out

    def convergence(self, sizes=None) -> dict[str, np.ndarray]:
        """Each quantity's estimate and interval for growing ``n`` (prefixes of the run): ``{"n": (n_sizes,),
        name: (n_sizes, 3)}``, the rows ``(estimate, low, high)`` as :meth:`estimates` gives them (the mean with
        its t interval; ``double_sided``: the probability with its Wilson interval, over the independent draws)."""
        if sizes is None:
            sizes = np.unique(np.geomspace(min(8, self.n), self.n, 12).astype(int))
        anti = self.sampler.antithetic
        if anti:
            sizes = np.unique(np.maximum(2, sizes // 2 * 2))
        out = {"n": np.asarray(sizes)}
        for name, x in self.quantities.items():
            if name == "double_sided":
                rows = []
                for k in sizes:
                    ok, indep = np.isfinite(x[:k]), x[:k][0::2] if anti else x[:k]
                    _, lo, hi = wilson_ci(int(indep[np.isfinite(indep)].sum()), int(np.isfinite(indep).sum()),
                                          self.level)
                    rows.append((float(x[:k][ok].mean()) if ok.any() else np.nan, lo, hi))
            else:
                rows = [mean_ci(x[:k], self.level, antithetic=anti) for k in sizes]
            out[name] = np.array(rows)
        return out

    @property
    def units(self) -> dict[str, str]:
        """The unit of each quantity (force: ``P_N`` for Eq. 7, ``N`` for the SI models)."""
        force = "P_N" if self.dataset.attrs.get("time_unit_of_model") == "t*" else "N"
        length = "x_st" if force == "P_N" else "m"
        return {"peak_force": force, "rattle_intensity": force, "impact_rate": "1/mesh cycle", "double_sided": "1",
                "sampler": f"{length} (uniform: half-widths; gaussian: standard deviations)"}

    def summary(self) -> dict:
        """JSON-ready summary: settings, counts, :meth:`estimates` and the quantities' ``units``."""
        return {"members": self.n, "failed": self.failed, "level": self.level,
                "sampler": dataclasses.asdict(self.sampler), **self.info, "estimates": self.estimates(),
                "units": self.units,
                "notes": {"impact_rate": "drive-flank impacts (contact re-established) per mesh cycle; not the "
                                         "impact_rate of rattlejax simulate and solution_metrics (both flanks per "
                                         "unit time)"}}

    def __str__(self) -> str:
        est = self.estimates()
        lines = [f"Monte Carlo: {self.n} realisations ({self.failed} failed), {int(self.level * 100)} % intervals"]
        for name in ("peak_force", "rattle_intensity", "impact_rate"):
            e = est[name]
            lines.append(f"  {name:17s} mean {e['mean']:.5g} [{e['mean_ci'][0]:.5g}, {e['mean_ci'][1]:.5g}]"
                         f"   q0.95 {e['q0.95']['estimate']:.5g} [{e['q0.95']['ci'][0]:.5g}, {e['q0.95']['ci'][1]:.5g}]"
                         f"   {self.units[name]}")
        notes = {est[name]["q0.95"].get("ci_note") for name in ("peak_force", "rattle_intensity", "impact_rate")}
        lines += [f"  (nan bounds: {note})" for note in sorted(notes - {None})]
        p = est["p_double_sided"]
        lines.append(f"  P(double-sided)   {p['estimate']:.4f} [{p['ci'][0]:.4f}, {p['ci'][1]:.4f}]")
        return "\n".join(lines)

    def plot(self, path=None, axes=None):
        """Histograms, exceedance curves and CI-against-N convergence in one figure (saved if ``path``): the
        figure is drawn by :func:`rattlejax.plot_distributions` (``axes``: an existing ``(2, 3)`` array)."""
        names = ("peak_force", "rattle_intensity")
        force_unit = "[P_N]" if self.dataset.attrs.get("time_unit_of_model", "t*") == "t*" else "[N]"
        labels = {"peak_force": f"peak mesh force {force_unit}",
                  "rattle_intensity": f"rattle intensity (RMS alternating force) {force_unit}"}
        conv = self.convergence()
        samples = {name: self.quantities[name][np.isfinite(self.quantities[name])] for name in names}
        curves = {name: exceedance(x, self.level) for name, x in samples.items()}
        s = self.sampler
        what = "half-widths" if s.kind == "uniform" else "standard deviations"
        length = "x_st" if force_unit == "[P_N]" else "m"
        title = (f"Monte Carlo: {self.n} realisations ({self.failed} failed) of {s.kind} pitch deviations, {what} "
                 f"pinion {s.pinion:.3g}, wheel {s.wheel:.3g} {length}; forces in {force_unit[1:-1]}")
        return plot_distributions(samples, curves, conv["n"], {name: conv[name] for name in names}, labels,
                                  self.level, path=path, axes=axes, title=title)


def monte_carlo(model, sampler: PitchSampler, n: int, *, seed: int = 0, level: float = 0.95, **ensemble_kwargs) -> MonteCarloReport:
    """Run ``n`` pitch-deviation realisations of ``model`` through :func:`rattlejax.run_ensemble` and report
    statistics with confidence intervals (:class:`MonteCarloReport`).

    Args:
        model: any rattlejax model (its own pitch deviations are replaced per realisation).
        sampler: e.g. :func:`iso_pitch_sampler` or a :class:`rattlejax.PitchSampler`.
        n: realisations; with an antithetic sampler, ``n`` is rounded up to even.
        seed: master seed (realisation ``r`` from ``fold_in(key(seed), r)``).
        level: confidence level of every interval.
        ensemble_kwargs: passed on (``transient``, ``duration``, ``unit``, ``store`` to resume, ``progress``,
            ``chunk_size``, ``devices``, ``solver`` (a :class:`rattlejax.SolverSettings`), ``rtol``, ``atol``, ...).
    """
    from .._models.model_base import AbstractRattleModel

    if not isinstance(model, AbstractRattleModel):
        raise ValueError(f"model = {type(model).__name__}: expected a rattlejax model (e.g. "
                         "rattlejax.GearRattle1DOF.paper_fig4(pitch_errors=False))")
    if not isinstance(sampler, PitchSampler):
        raise ValueError(f"sampler = {type(sampler).__name__}: expected a rattlejax.PitchSampler (e.g. "
                         "rattlejax.iso_pitch_sampler(6, rattlejax.default_gear_pair(), length_unit=6e-6))")
    n = check_int("n", n, lower=1)
    if not (0.0 < level < 1.0):
        raise ValueError(f"level = {level!r} is out of range: allowed 0 < level < 1")
    grid = ensemble_kwargs.get("grid") or {}
    several = {k: len(np.atleast_1d(v)) for k, v in grid.items() if len(np.atleast_1d(v)) > 1}
    if several:
        raise ValueError(f"grid = {several} (values per path): monte_carlo pools its members into one sample, so "
                         f"every grid path must have one value; run one monte_carlo per parameter point, or "
                         f"rattlejax.run_ensemble(grid=..., realisations=...) and rattlejax.member_quantities per "
                         f"point")
    z2 = model.tooth_counts[1]  # None for Eq. 6 / Eq. 7, which do not carry the wheel
    if z2 is not None and sampler.z2 != z2:
        raise ValueError(f"sampler.z2 = {sampler.z2} but the model's wheel has {z2} teeth")
    if sampler.antithetic and n % 2:
        n += 1
    ds = run_ensemble(model, realisations=n, pitch=sampler, seed=seed, **ensemble_kwargs)
    info = {"seed": seed, "iso_edition": ISO1328_EDITION}
    return MonteCarloReport(ds, member_quantities(ds), sampler, level, info)
