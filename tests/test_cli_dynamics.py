"""``rattlejax orbits`` and ``rattlejax basins`` at --quick size: what they write satisfies identities and agrees
with an independent solve; bad configuration exits with code 2 before anything is written."""

import json
import math

import numpy as np
import pytest
import xarray as xr

import rattlejax as rj
from rattlejax._cli.cli import main

ZETA = 1e-2

@pytest.fixture(scope="module")
def orbit_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("orbits")
    rc = main(["orbits", "--quick", "--no-progress", "--out", str(out)])
    return rc, out, json.loads((out / "summary.json").read_text())


def test_orbits_command_satisfies_liouville_and_closes(orbit_run):
    rc, out, s = orbit_run
    assert rc == 0 and s["command"] == "orbits" and s["converged"] == [True]
    assert s["solver"]["rtol"] == 1e-10 and s["solver"]["method"] == "tsit5"  # the built-in study's settings
    assert all((out / f).exists() for f in s["files"]) and (out / "orbits.png").stat().st_size > 5_000
    # Eq. 7 with damping acting always: trace of the Jacobian = -2 zeta, so prod(mu) = exp(-2 zeta T) (Liouville)
    mu = np.array(s["multipliers_real"][0]) + 1j * np.array(s["multipliers_imag"][0])
    T = s["period"][0]
    assert np.prod(mu).real == pytest.approx(math.exp(-2 * ZETA * T), rel=1e-5)
    assert abs(s["identity_liouville_plus_2zeta"][0]) < 1e-7
    # the summary says what liouville and the period are, and its numbers are what it says
    assert s["units"]["period"].startswith("t*") and s["units"]["liouville"] == "1/t*"
    assert s["liouville"][0] == pytest.approx(np.sum(np.log(np.abs(mu))) / T, rel=1e-9)
    assert "1 + max |y0|" in s["notes"]["converged"]
    # the orbit closes under an independent, tighter integration (dopri8, 1e-12) over one period
    m = rj.GearRattle1DOF.paper_fig4(zeta=ZETA, pitch_errors=False)
    y0 = np.array(s["y0"][0])
    sol = rj.solve(m, T, unit="time", y0=y0, save="final", solver="dopri8", rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(sol.ys[-1]), y0, atol=1e-6)
    ds = xr.open_dataset(out / "results.nc")
    assert ds.y0.shape == (1, 2) and int(ds.stable[0]) == 1 and s["impact_class"] == ["double-sided"]


def test_basins_command_fractions_and_the_orbit(orbit_run, tmp_path):
    # two basins members at phase 0: on the Newton orbit, and at rest (a long chaotic transient at zeta = 1e-2).
    # Solved at 1e-10: at the study's 1e-8 the member on the orbit ends 5e-5 (classic emitters: 8e-5) from it after
    # the quick run's 13 excitation periods, and under the suite's classic emitters it was then labelled aperiodic;
    # at 1e-10 it ends within 6e-7 of the orbit, period 12, under both emitters (measured 2026-12-21)
    _, _, orbit = orbit_run
    y = orbit["y0"][0]
    out = tmp_path / "basins"
    assert main(["basins", "--quick", "--no-progress", "--out", str(out), "--set", f"basins.x=[{y[0]!r}, 0.0]",
                 "--set", f"basins.y=[{y[1]!r}]", "--set", "basins.phases=[0.0]",
                 "--set", "basins.lyapunov_members=0",  # the exponents per attractor: tests/test_basins.py
                 "--set", "solver.rtol=1e-10", "--set", "solver.atol=1e-10"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["engine"] == "affine"  # Eq. 7, phase 0: the exact engine (tests/test_basins.py compares it with diffrax)
    assert s["fractions_sum"] == pytest.approx(1.0) and sum(s["fractions"]) == pytest.approx(1.0)
    np.testing.assert_allclose(np.sum(s["phase_fractions"], axis=1), 1.0)
    ds = xr.open_dataset(out / "results.nc")
    label = np.asarray(ds.label)
    assert label.shape == (1, 2, 1)
    # the dataset's labels give the summary's fractions
    np.testing.assert_allclose(np.bincount(label.ravel(), minlength=s["n_attractors"]) / label.size, s["fractions"])
    # the member started on the Newton orbit is still on it after the transient: found by brute force as a
    # period-12 (one excitation period) double-sided attractor at the orbit's state (t_end is a whole number of
    # excitation periods, so the section is the orbit's)
    k = int(label[0, 0, 0])
    a = s["attractors"][k]
    assert a["period_mesh"] == 12 and a["impact_class"] == "double-sided"
    assert s["t_end"] / orbit["period"][0] == pytest.approx(round(s["t_end"] / orbit["period"][0]), abs=1e-9)
    np.testing.assert_allclose(a["state"], y, atol=1e-4)
    assert "lyapunov" not in a


def test_orbits_warns_when_the_orbit_does_not_rattle(tmp_path, capsys):
    # a mean load of 2 P_N against harmonic amplitudes 0.26 + 0.06: the teeth never separate. Three backlash values
    # with a guess each: --quick keeps the first and the last value and their guesses (the guess rows are checked
    # against the study's three values)
    out = tmp_path / "quiet"
    assert main(["orbits", "--quick", "--no-progress", "--out", str(out), "--set", "parameters.mean_force=2.0",
                 "--set", "orbits.param=eta", "--set", "orbits.values=[10.0, 16.6666, 20.0]",
                 "--set", "orbits.guess=[[2.0, 0.0], [2.0, 0.0], [2.0, 0.0]]"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["values"] == [10.0, 20.0]
    assert s["impact_class"] == ["none", "none"] and s["converged"] == [True, True]
    assert "2 of 2 members do not rattle" in s["rattle_warning"]
    err = [line for line in capsys.readouterr().err.splitlines() if "do not rattle" in line]
    assert len(err) == 1


@pytest.mark.parametrize("command, overrides, message", [
    ("orbits", ["orbits.guesss=[0.0, 0.0]"], "unknown key orbits.guesss (did you mean 'guess'?)"),
    ("orbits", ["orbits.guess=[0.0]"], "orbits.guess = [0.0] is out of range"),
    ("orbits", ["orbits.mode=branch"], "orbits.mode = 'branch' is not allowed"),
    ("orbits", ["orbits.param=\"zeta\""], "orbits.param and orbits.values go together"),
    ("orbits", ["orbits.param=\"eta\"", "orbits.values=[-1.0]"], "orbits.values: eta = -1.0"),
    # the study sets parameters.zeta: a list over zeta would replace it without a word
    ("orbits", ["orbits.param=\"zeta\"", "orbits.values=[1e-2, 2e-2]"],
     "orbits.param = 'zeta' and parameters.zeta both set 'zeta'"),
    ("orbits", ["orbits.param=\"etaa\"", "orbits.values=[1.0]"], "orbits.param = 'etaa': parameter 'etaa'"),
    # a branch from another zeta than the study's (one from parameters.zeta itself is the tutorial's command)
    ("orbits", ["orbits.mode=continuation", "orbits.param=zeta", "orbits.start=0.02", "orbits.stop=0.03"],
     "or start the continuation at it, 0.02 now"),
    ("orbits", ["orbits.period=0.5"], "is not a period of the model's vector field"),
    ("basins", ["basins.phases=[1.5]"], "basins.phases = [1.5] is out of range"),
    ("basins", ["basins.components=[\"z\", \"v\"]"], "'v' is not a state of this model"),
    ("basins", ["basins.max_period=40"], "basins.max_period = 40 is out of range"),
    ("basins", ["time.transient=3"], "[time] is not used by the basins command"),
])
def test_bad_configuration_exits_2(command, overrides, message, tmp_path, capsys):
    out = tmp_path / "never"
    argv = [command, "--quick", "--out", str(out)] + [a for o in overrides for a in ("--set", o)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not out.exists()
