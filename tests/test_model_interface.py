"""The declared model interface (AbstractRattleModel): every consumer reads these members, nothing dispatches on
hasattr. Checked against closed forms (Eq. 7 / Eq. 6 periods and linear frequencies) and the Jacobian of the
vector field, which the members do not use."""

import math
import re
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rattlejax as rj

SRC = Path(__file__).resolve().parents[1] / "src" / "rattlejax"


def _eq7(k=1.7, pitch=None):
    return rj.GearRattle1DOF(zeta=0.0, eta=2.0, nu=0.3, amplitudes=[0.1], z1=20, cylinders=6,
                             stiffness=rj.ConstantStiffness(k), pitch=pitch)


def _eq6(k=1.3):
    torque = rj.EngineTorque(speed=80.0, amplitudes=[5.0], cylinders=4)
    return rj.GearRattle1DOFDimensional(mass=0.4, damping=0.0, pair_stiffness=2e8, nominal_load=1e3, torque=torque,
                                        base_radius=0.03, backlash=1e-4, z1=23, stiffness=rj.ConstantStiffness(k))


def _jacobian_frequency(model):
    """Undamped frequency [cycles per model time unit] from the eigenvalues of the vector field's Jacobian in
    contact (deflection inside the drive flank): an independent linearisation."""
    y = jnp.array([0.5 * float(model.backlash_gap) * 1e-3, 0.0])
    jac = jax.jacfwd(lambda yy: model.vector_field(0.1, yy))(y)
    return float(np.max(np.abs(np.linalg.eigvals(np.asarray(jac)).imag))) / (2 * math.pi)


@pytest.mark.parametrize("make", [_eq7, _eq6])
def test_single_dof_natural_frequency_is_the_linearised_one(make):
    model = make()
    assert model.natural_frequencies()["f_n"] == pytest.approx(_jacobian_frequency(model), rel=1e-12)


def test_time_units_and_span_scales_follow_the_closed_forms():
    eq7, eq6 = _eq7(), _eq6()
    assert eq7.time_unit == "t*" and eq7.is_dimensionless
    assert eq6.time_unit == "s" and not eq6.is_dimensionless and eq6.to_dimensionless().is_dimensionless
    assert rj.default_driveline().time_unit == "s" == rj.default_driveline(relative=False).time_unit
    # Eq. 7: T_z = 2 pi / nu, first harmonic (N_e / 2) nu / z1; Eq. 6: T_z = 2 pi / (z1 Omega_e)
    assert eq7.time_scale("mesh") == pytest.approx(2 * math.pi / 0.3, rel=1e-14)
    assert eq7.time_scale("excitation") == pytest.approx(2 * math.pi / (3 * 0.3 / 20), rel=1e-14)
    assert eq6.time_scale("mesh") == pytest.approx(2 * math.pi / (23 * 80.0), rel=1e-14)
    assert eq7.time_scale("time") == 1.0
    with pytest.raises(ValueError, match="unit = 'cycles'"):
        eq7.time_scale("cycles")


def test_cycles_spanned_counts_the_cycles_a_span_touches():
    model = _eq7()
    period = model.time_scale("mesh")
    assert model.cycles_spanned(0.0, 3.5 * period, spare=0) == 3
    assert model.cycles_spanned(0.2 * period, 0.9 * period, spare=0) == 0
    assert model.cycles_spanned(0.9 * period, 1.1 * period) == 3


def test_tooth_counts_and_with_pitch_on_every_model():
    params = rj.default_driveline_parameters()
    for model in (_eq7(), _eq6(), rj.default_driveline(), rj.default_driveline(relative=False)):
        z1, z2 = model.tooth_counts
        assert (z1, z2) == ((params.z1, params.z2) if isinstance(model, (rj.Driveline3DOF, rj.Driveline4DOF))
                            else (model.z1, None))
        pitch = rj.PitchDeviations.uniform(jax.random.key(1), z1, z2 or 31, 0.1, 0.1)
        with_errors = rj.with_pitch(model, pitch)
        assert eqx.tree_equal(with_errors.pitch, pitch) and with_errors.has_jumps and type(with_errors) is type(model)
        t = jnp.linspace(0.0, 3.0, 7) * model.time_scale("mesh")
        np.testing.assert_array_equal(with_errors.transmission_error(t), pitch(t, model.mesh_period))
        clean = rj.with_pitch(with_errors, None)
        assert clean.pitch is None and not clean.has_jumps
        np.testing.assert_array_equal(clean.transmission_error(t), np.zeros(7))


def test_every_parameter_is_a_strong_float_so_setting_one_keeps_the_compiled_program():
    """A weakly typed default (``jnp.asarray(0.0)``) beside a value set by set_path (a strong float64) made two
    compiled programs of one model structure: jit keys on weak types. Every leaf of every model is strong."""
    pitch = rj.PitchDeviations.uniform(jax.random.key(1), 20, 31, 0.1, 0.1)
    models = (_eq7(), _eq6(), rj.GearRattle1DOF.paper_fig4(), rj.default_driveline(),
              rj.default_driveline(relative=False), rj.with_pitch(_eq7(), pitch))
    for model in models:
        weak = [jax.tree_util.keystr(p) for p, leaf in jax.tree_util.tree_leaves_with_path(model)
                if getattr(leaf, "weak_type", False)]
        assert not weak, (type(model).__name__, weak)
        for path in rj.scalar_paths(model):
            moved = rj.set_path(model, path, float(rj.get_path(model, path)) * 1.01 + 0.01)
            assert jax.tree_util.tree_map(jax.typeof, moved) == jax.tree_util.tree_map(jax.typeof, model), path


def test_stack_models_stacks_every_leaf_on_the_host_and_under_jit():
    """A batch of ``B`` models: each leaf is the members' leaves stacked (same dtype, strong), with no XLA compile
    (jnp.stack of B arrays compiled a B-operand concatenate per batch size: minutes at 10^4), and stacking traced
    models inside jit still works."""
    from jax import monitoring

    base = rj.GearRattle1DOF.paper_fig4()
    models = [rj.set_path(base, "zeta", 0.01 * (i + 1)) for i in range(37)]  # a batch size no other test uses
    compiles, listening = [], [True]
    monitoring.register_event_duration_secs_listener(
        lambda name, d, **kw: compiles.append(name) if listening[0] and name.endswith("backend_compile_duration")
        else None)
    try:
        batch = rj.stack_models(models)
    finally:
        listening[0] = False
    assert not compiles, compiles
    per_member = [jax.tree_util.tree_leaves(m) for m in models]
    for i, (path, leaf) in enumerate(jax.tree_util.tree_leaves_with_path(batch)):
        expect = np.stack([np.asarray(leaves[i]) for leaves in per_member])
        np.testing.assert_array_equal(np.asarray(leaf), expect, err_msg=jax.tree_util.keystr(path))
        assert leaf.dtype == per_member[0][i].dtype and not leaf.weak_type, jax.tree_util.keystr(path)
    np.testing.assert_allclose(np.asarray(batch.zeta), 0.01 * np.arange(1, 38))
    traced = jax.jit(lambda m: rj.stack_models([m, rj.set_path(m, "zeta", 0.5)]).zeta)(base)
    np.testing.assert_allclose(np.asarray(traced), [float(base.zeta), 0.5])


def test_reference_lines_read_the_declared_members():
    model = _eq7()
    lines = rj.reference_lines(model, n_orders=2)
    f_mesh = 0.3 / (2 * math.pi)
    assert lines["mesh"] == pytest.approx(f_mesh, rel=1e-14)
    assert lines["rot*1"] == pytest.approx(f_mesh / 20, rel=1e-14)  # the pinion turns once per z1 cycles
    assert lines["E1"] == pytest.approx(3 * f_mesh / 20, rel=1e-14)  # firing: N_e / 2 per revolution
    assert lines["f_n"] == pytest.approx(math.sqrt(1.7) / (2 * math.pi), rel=1e-14)
    drive = rj.reference_lines(rj.default_driveline())
    modes = rj.linear_modes(rj.default_driveline_parameters()).frequencies_hz
    assert [drive[f"mode{i}"] for i in (1, 2, 3)] == pytest.approx(list(modes), rel=1e-14)


#: The modules that consumed the model by hasattr / getattr guesses before the interface was declared (issue 13).
CONSUMERS = ("_analysis/plots.py", "_analysis/spectrum.py", "_analysis/metrics.py", "_analysis/impacts.py",
             "_paths.py", "_dynamics/lyapunov.py", "_design/sensitivity.py", "_design/objective.py",
             "_design/design.py", "_ensembles/montecarlo.py", "_solver/solve.py", "_models/model_base.py",
             "_models/driveline.py", "_models/reduction.py", "_models/modes.py")


def test_no_hasattr_dispatch_in_the_model_consumers():
    """Generic uses stay: walking a module's fields by name (``_paths``) and validation loops over field names
    (``getattr(self, name)``, ``getattr(obj, ...)``)."""
    allowed = re.compile(r"getattr\((self|obj), ")
    bad = []
    for name in CONSUMERS:
        for n, line in enumerate((SRC / name).read_text().splitlines(), 1):
            if re.search(r"\b(hasattr|getattr)\(", line) and not allowed.search(line):
                bad.append(f"{name}:{n}: {line.strip()}")
    assert not bad, bad
