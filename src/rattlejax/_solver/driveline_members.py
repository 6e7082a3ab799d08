"""Per-member data of an Eq. 3 ensemble for the driveline engine, and its lean right-hand side.

The members of a stacked :class:`rattlejax.Driveline3DOF` (every array leaf with a leading member axis ``(B,)``,
see :func:`rattlejax.stack_models`) differ in any physical parameter that does not enter the time-only terms:
inertias, shaft, clutch (stiffnesses, stage angle, hysteresis, damping, smoothing widths), mesh stiffness and
damping, backlash and its smoothing width, base radii, wheel drag (with the engine's mean torque that balances
it) and pitch deviations. The time-only terms, the Eq. 8 stiffness ``k(t)`` and the engine's harmonics, are
shared: they are computed once per Runge-Kutta stage for all members (issue 16: XLA:CPU would otherwise repeat
this cheap element-wise work in every fusion of the step).

:func:`field` is the Eq. 3 vector field of :meth:`rattlejax.Driveline3DOF.vector_field` with the equivalent
inertias folded into per-member coefficients and ``k(t)``, ``T_e(t) - T_e0`` and the transmission error ``e``
passed in; the clutch and backlash laws are the model's own kernels (same smoothing), so the two agree to
rounding (``tests/test_driveline_engine.py``).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._kernels.backlash import backlash, damping_factor
from .._kernels.clutch import DualStageClutch
from .._kernels.forcing import EngineTorque
from .._kernels.stiffness import AbstractMeshStiffness, SatoStiffness, ConstantStiffness
from .._models.driveline import Driveline3DOF


class Members(eqx.Module):
    """Per-member coefficients ``(B,)`` of Eq. 3 (SI units) and the member clutches (a batched
    :class:`rattlejax.DualStageClutch`). ``c_*``: the Eq. 3 coefficients divided by the equivalent inertias."""

    clutch: DualStageClutch
    c_te1: jax.Array  # I2/(I1+I2)/J1 [1/(kg m^2)]
    c_cl1: jax.Array  # 1/J1
    c_s1: jax.Array  # I1/(I1+I2)/J1
    c_s2: jax.Array  # 1/J2
    c_cl2: jax.Array  # I3/(I2+I3)/J2
    c_rp2: jax.Array  # I2/(I2+I3)/J2
    c_s3: jax.Array  # I4/(I3 u^2+I4)/J3
    c_rp3: jax.Array  # 1/J3
    drag3: jax.Array  # u I3/(I3 u^2+I4) T_D0 / J3 [1/s^2]
    ks: jax.Array
    cs: jax.Array
    kgl: jax.Array
    cg: jax.Array
    eta: jax.Array
    width: jax.Array
    r3: jax.Array
    te0: jax.Array  # engine mean torque T_e0 [N m]

    def take(self, idx):
        """The members ``idx`` (``(capacity,)``; out-of-range entries read member 0: their lanes are dropped)."""
        return jax.tree_util.tree_map(lambda a: jnp.take(a, idx, axis=0, mode="clip"), self)


def members_of(model: Driveline3DOF) -> Members:
    """Per-member coefficients of a stacked model (leaves ``(B,)``)."""
    p = model.params
    i1, i2, i3, i4, u = p.inertia1, p.inertia2, p.inertia3, p.inertia4, p.ratio
    j1, j2, j3 = model.equivalent_inertias
    d3 = i3 * u**2 + i4
    return Members(
        clutch=p.clutch,
        c_te1=i2 / (i1 + i2) / j1, c_cl1=1.0 / j1, c_s1=i1 / (i1 + i2) / j1,
        c_s2=1.0 / j2, c_cl2=i3 / (i2 + i3) / j2, c_rp2=i2 / (i2 + i3) / j2,
        c_s3=i4 / d3 / j3, c_rp3=1.0 / j3, drag3=u * i3 / d3 * p.drag_torque / j3,
        ks=p.shaft_stiffness, cs=p.shaft_damping, kgl=p.pair_stiffness, cg=p.mesh_damping, eta=p.backlash,
        width=p.backlash_width, r3=p.base_radius3, te0=p.engine.mean,
    )


def _ramp(x, w, smooth: bool):
    """:func:`rattlejax.smooth_ramp` for members that all have ``w > 0`` (``smooth``) or all ``w = 0``: the
    same formula without the branch the members do not use (the library form computes both for every call)."""
    if not smooth:
        return jnp.maximum(x, 0.0)
    s = jnp.clip((x + 0.5 * w) / w, 0.0, 1.0)
    return jnp.where(x >= 0.5 * w, x, w * s**3 * (1.0 - 0.5 * s))


def _step(x, w, smooth: bool):
    """:func:`rattlejax.smooth_step`, specialised as :func:`_ramp`."""
    if not smooth:
        return jnp.where(x > 0, 1.0, jnp.where(x < 0, 0.0, 0.5))
    s = jnp.clip((x + 0.5 * w) / w, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def _clutch_torque(c: DualStageClutch, psi, rate, smooth):
    """:meth:`rattlejax.DualStageClutch.torque` with the stage indicator computed once."""
    sa, sr = smooth[1], smooth[2]
    chi = _step(psi + c.psi_lim, c.angle_width, sa) - _step(psi - c.psi_lim, c.angle_width, sa)
    extra = _ramp(psi - c.psi_lim, c.angle_width, sa) - _ramp(-psi - c.psi_lim, c.angle_width, sa)
    sign = 2.0 * _step(rate, c.rate_width, sr) - 1.0
    return c.k1 * psi + (c.k2 - c.k1) * extra + chi * (0.5 * c.hysteresis * sign + (c.c1 - c.c2) * rate) + c.c2 * rate


def field(y, k, te, e, m: Members, damping_mode: str, smooth=None, *, with_force: bool = False):
    """Eq. 3 right-hand side for a batch of members.

    Args:
        y: tuple of six ``(B,)`` arrays ``(psi1, psi2, psi3, psi1', psi2', psi3')`` [rad, rad/s].
        k: dimensionless mesh stiffness ``k(t)`` (scalar or ``(B,)``); te: engine torque less its mean,
            ``T_e(t) - T_e0`` [N m] (scalar or ``(B,)``); e: transmission error ``(B,)`` [m].
        m: the members' coefficients; damping_mode: ``"always"`` or ``"contact"`` (static).
        smooth: static ``(backlash, clutch angle, clutch rate)`` flags, each True when every member's width is
            positive, False when every one is 0 (see :func:`smoothing_flags`); None: the library kernels (any mix).
        with_force: also return the mesh force ``k_gl k(t) F(d) + c_g r3 psi3' chi`` [N] (the model's
            :meth:`rattlejax.Driveline3DOF.mesh_force`), which the field computes anyway.

    Returns:
        the six derivatives, a tuple of ``(B,)`` arrays (with ``with_force``: ``(derivatives, force)``).
    """
    psi1, psi2, psi3, w1, w2, w3 = y
    s = m.cs * w2 + m.ks * psi2
    d = m.r3 * psi3 + e
    if smooth is None:
        t_cl = m.clutch.torque(psi1, w1)
        elastic = m.kgl * k * backlash(d, m.eta, m.width)
        factor = damping_factor(damping_mode, d, m.eta, m.width)
    else:
        t_cl = _clutch_torque(m.clutch, psi1, w1, smooth)
        sb = smooth[0]
        elastic = m.kgl * k * (_ramp(d, m.width, sb) - _ramp(-d - m.eta, m.width, sb))
        factor = 1.0 if damping_mode == "always" else _step(d, m.width, sb) + _step(-d - m.eta, m.width, sb)
    force = elastic + m.cg * m.r3 * w3 * factor
    rp = m.r3 * force
    a1 = m.c_te1 * (te + m.te0) - m.c_cl1 * t_cl + m.c_s1 * s
    a2 = -m.c_s2 * s + m.c_cl2 * t_cl + m.c_rp2 * rp
    a3 = m.c_s3 * s - m.c_rp3 * rp + m.drag3
    if with_force:
        return (w1, w2, w3, a1, a2, a3), force
    return (w1, w2, w3, a1, a2, a3)


def smoothing_flags(model: Driveline3DOF):
    """Host side: ``(backlash, clutch angle, clutch rate)`` smoothing flags for :func:`field` (True: every
    member's width > 0, False: every width 0), or None when the members mix smoothed and exact kernels."""
    p = model.params
    flags = []
    for w in (p.backlash_width, p.clutch.angle_width, p.clutch.rate_width):
        w = np.asarray(w, dtype=float)
        if np.all(w > 0):
            flags.append(True)
        elif np.all(w == 0):
            flags.append(False)
        else:
            return None
    return tuple(flags)


def zone(y, e, m: Members):
    """Which smooth piece of Eq. 3 the state is in (an int per member): backlash (back flank, its band, gap, drive
    band, drive flank), clutch stage (with its bands) and friction sign (with its band). Inside one piece the
    right-hand side is smooth; a change between the ends of a step marks a crossing."""
    psi1, psi3, w1 = y[0], y[2], y[3]
    c = m.clutch
    d = m.r3 * psi3 + e
    hw, aw, rw = 0.5 * m.width, 0.5 * c.angle_width, 0.5 * c.rate_width
    zb = (d > hw).astype(jnp.int32) + (d >= -hw) + (d > -m.eta + hw) + (d >= -m.eta - hw)
    zc = (psi1 > c.psi_lim + aw).astype(jnp.int32) + (psi1 >= c.psi_lim - aw) + (psi1 > -c.psi_lim + aw) + (
        psi1 >= -c.psi_lim - aw)
    zf = (w1 > rw).astype(jnp.int32) + (w1 >= -rw)
    return zb + 5 * zc + 25 * zf


def state_scale(m: Members, fundamental) -> jax.Array:
    """Per-member scale of each state component ``(6, B)`` for the error control: the clutch stage angle
    ``Psi_lim``, the shaft twist at the stage-1 limit torque ``k_c1 Psi_lim / k_s``, the backlash angle
    ``eta / r3``, and these times the firing angular frequency for the rates (``Psi_lim = 0``: ``eta / r3``)."""
    c = m.clutch
    gap = m.eta / m.r3
    a1 = jnp.where(c.psi_lim > 0, c.psi_lim, gap)
    a2 = c.k1 * a1 / m.ks
    return jnp.stack([a1, a2, gap, fundamental * a1, fundamental * a2, fundamental * gap])


def shared_terms(model: Driveline3DOF):
    """The time-only data of a stacked model, checked to be the same for every member (host side).

    Returns:
        ``(stiffness, engine, period)``: member 0's :class:`SatoStiffness`/:class:`ConstantStiffness`, its
        :class:`EngineTorque` (harmonics shared; the mean is per member) and the mesh period [s].
    """
    p = model.params

    def first(tree):
        return jax.tree_util.tree_map(lambda a: jnp.asarray(a)[0] if jnp.ndim(a) else jnp.asarray(a), tree)

    def same(name, value):
        v = np.asarray(value, dtype=float)
        v0 = v.reshape(v.shape[0], -1)[0] if v.ndim else v
        if v.ndim and not np.all(v.reshape(v.shape[0], -1) == v0):
            raise ValueError(f"{name} = {np.unique(v).tolist()[:4]}... differs between members: allowed one value "
                             "for all (a time-only term, shared by the driveline engine)")

    if not isinstance(p.stiffness, (SatoStiffness, ConstantStiffness)):
        raise ValueError(f"stiffness = {type(p.stiffness).__name__} is not supported by the driveline engine: "
                         "allowed SatoStiffness or ConstantStiffness")
    for name, leaf in (("engine.speed", p.engine.speed), ("engine.amplitudes", p.engine.amplitudes),
                       ("engine.phases", p.engine.phases)):
        same(name, leaf)
    for i, leaf in enumerate(jax.tree_util.tree_leaves(p.stiffness)):
        same(f"stiffness field {i}", leaf)
    stiffness: AbstractMeshStiffness = first(p.stiffness)
    engine: EngineTorque = first(p.engine)
    if p.pitch is not None:
        width = np.asarray(p.pitch.width, dtype=float)
        if np.any(width != 0):
            raise ValueError(f"pitch width = {float(np.max(width))} is not supported by the driveline engine: "
                             "allowed 0 (exact jumps at the mesh-cycle starts, which are grid points)")
    period = float(2.0 * np.pi / (p.z1 * float(engine.speed)))
    return stiffness, engine, period
