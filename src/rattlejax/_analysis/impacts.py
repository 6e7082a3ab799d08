"""Impact classification and contact statistics from sampled mesh deflections.

The mesh deflection ``d = x + e(t)`` decides the contact state: drive flank ``d > 0``, gap ``-eta <= d <= 0``,
back flank ``d < -eta``. From samples the crossings are located by linear interpolation between neighbouring
samples (resolution: the sample spacing; use at least ~20 samples per natural period, e.g. 32 per mesh period
for Eq. 7 at the paper's ``nu``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

IMPACT_CLASSES = ("none", "single-sided", "double-sided")


@dataclasses.dataclass(frozen=True)
class ImpactStatistics:
    """Contact statistics of one member or a batch (arrays with the batch's leading shape).

    Attributes:
        impact_class: 0 none (no impacts: the teeth stay in contact, or the wheel floats in the gap without
            touching a flank), 1 single-sided (leaves and regains the drive flank, never reaches the back
            flank), 2 double-sided (the back flank is reached); names in ``IMPACT_CLASSES``.
        drive_losses / drive_impacts: contact losses of / re-contacts on the drive flank (counts).
        back_impacts / back_losses: arrivals on / departures from the back flank (counts).
        drive_impact_speed / back_impact_speed: mean approach speed at the re-contacts [deflection unit / time].
        drive_impact_energy / back_impact_energy: sum of ``v^2 / 2`` at the re-contacts (per unit mass).
        fraction_gap / fraction_back: fraction of samples in the gap / on the back flank (so the contact
            fraction is ``1 - fraction_gap``, see :attr:`fraction_contact`).
        duration: time covered by the samples.
    """

    impact_class: np.ndarray
    drive_losses: np.ndarray
    drive_impacts: np.ndarray
    back_impacts: np.ndarray
    back_losses: np.ndarray
    drive_impact_speed: np.ndarray
    back_impact_speed: np.ndarray
    drive_impact_energy: np.ndarray
    back_impact_energy: np.ndarray
    fraction_gap: np.ndarray
    fraction_back: np.ndarray
    duration: np.ndarray

    @property
    def fraction_contact(self) -> np.ndarray:
        """Fraction of samples with a flank in contact (drive or back)."""
        return 1.0 - self.fraction_gap

    @property
    def rattles(self) -> np.ndarray:
        """Whether the window shows rattle: at least one impact (re-contact on either flank)."""
        return (self.drive_impacts + self.back_impacts) > 0

    @property
    def impact_rate(self) -> np.ndarray:
        """Re-contacts on either flank per unit time."""
        return (self.drive_impacts + self.back_impacts) / self.duration

    @property
    def back_impact_rate(self) -> np.ndarray:
        return self.back_impacts / self.duration

    @property
    def impact_energy_rate(self) -> np.ndarray:
        """``sum v^2 / 2`` over all re-contacts per unit time (per unit mass)."""
        return (self.drive_impact_energy + self.back_impact_energy) / self.duration

    def class_names(self):
        return np.asarray(IMPACT_CLASSES)[self.impact_class]


def _crossing_speeds(d, v, mask):
    # speed of the deflection at the crossing, interpolated linearly between the two samples
    return np.where(mask, 0.5 * (np.abs(v[..., :-1]) + np.abs(v[..., 1:])), 0.0)


def impact_statistics(ts, deflection, rate, gap) -> ImpactStatistics:
    """Impact statistics from samples.

    Args:
        ts: sample times, shape ``(..., n)`` or ``(n,)``.
        deflection: mesh deflection ``d``, shape ``(..., n)``.
        rate: its time derivative (the relative velocity), shape ``(..., n)``.
        gap: backlash in the unit of ``d``, scalar or shape ``(...)``.
    """
    d = np.asarray(deflection, dtype=float)
    v = np.asarray(rate, dtype=float)
    ts = np.asarray(ts, dtype=float)
    eta = np.asarray(gap, dtype=float)[..., None]
    drive = d > 0
    back = d < -eta
    gap_state = ~drive & ~back
    losses = drive[..., :-1] & ~drive[..., 1:]
    regains = ~drive[..., :-1] & drive[..., 1:]
    back_in = ~back[..., :-1] & back[..., 1:]
    back_out = back[..., :-1] & ~back[..., 1:]
    s_drive = _crossing_speeds(d, v, regains)
    s_back = _crossing_speeds(d, v, back_in)
    n_drive, n_back = regains.sum(-1), back_in.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_drive = np.where(n_drive > 0, s_drive.sum(-1) / np.maximum(n_drive, 1), 0.0)
        mean_back = np.where(n_back > 0, s_back.sum(-1) / np.maximum(n_back, 1), 0.0)
    # a wheel floating in the gap all window long (never touching) is "none", not single-sided
    single = (~drive).any(-1) & drive.any(-1)
    cls = np.where(back.any(-1), 2, np.where(single, 1, 0))
    return ImpactStatistics(
        impact_class=cls,
        drive_losses=losses.sum(-1),
        drive_impacts=n_drive,
        back_impacts=n_back,
        back_losses=back_out.sum(-1),
        drive_impact_speed=mean_drive,
        back_impact_speed=mean_back,
        drive_impact_energy=0.5 * (s_drive**2).sum(-1),
        back_impact_energy=0.5 * (s_back**2).sum(-1),
        fraction_gap=gap_state.mean(-1),
        fraction_back=back.mean(-1),
        duration=ts[..., -1] - ts[..., 0],
    )


def impacts_per_cycle(ts, deflection, gap, period) -> dict[str, np.ndarray]:
    """Counts per mesh cycle (``period`` = mesh period) or per excitation period (``period`` = that period):
    drive-flank losses and re-contacts, back-flank arrivals and departures, each of shape ``(..., n_cycles)``
    for the whole cycles covered by ``ts`` (cycle ``k`` = ``[t0 + k period, t0 + (k+1) period)``)."""
    d = np.asarray(deflection, dtype=float)
    ts = np.asarray(ts, dtype=float)
    eta = np.asarray(gap, dtype=float)[..., None]
    drive, back = d > 0, d < -eta
    events = {
        "drive_losses": drive[..., :-1] & ~drive[..., 1:],
        "drive_impacts": ~drive[..., :-1] & drive[..., 1:],
        "back_impacts": ~back[..., :-1] & back[..., 1:],
        "back_losses": back[..., :-1] & ~back[..., 1:],
    }
    t_ev = ts[..., 1:]
    n_cycles = int(np.floor((ts[..., -1] - ts[..., 0]).min() / period + 1e-9))
    cycle = np.floor((t_ev - ts[..., :1]) / period + 1e-9).astype(int)
    out = {}
    for name, ev in events.items():
        counts = np.zeros(ev.shape[:-1] + (n_cycles,), dtype=int)
        for c in range(n_cycles):
            counts[..., c] = (ev & (cycle == c)).sum(-1)
        out[name] = counts
    return out
