"""The models' parameters from a scenario: the one place where the file format's types (:mod:`formation_jax._scenario`)
become the physics' parameters, so that no physics module imports the file format.

- :func:`model_params`: :class:`~formation_jax._models.relative.dynamics.ModelParams`, what the relative model's
  vector field needs (and every other engine on top of it), derived differentiably.
- :func:`absolute_params`: :class:`~formation_jax._models.absolute.engine.AbsoluteParams` for seed 000's absolute
  formation.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax.numpy as jnp

from .._math.linalg import inv3
from .._orbit.kepler import semi_latus_rectum
from .._scenario import Scenario
from .relative.dynamics import ModelParams

if TYPE_CHECKING:
    from .absolute.engine import AbsoluteParams

__all__ = ["model_params", "absolute_params"]


def model_params(sc: Scenario) -> ModelParams:
    """The relative model's parameters of ``sc`` (differentiable in every floating-point leaf): the orbit's
    semi-latus rectum, the inverse inertias, the ballistic coefficients $B = C_d A / m$ of the followers and the
    leader, the constant inputs and the perturbation switches."""
    o, f, pt = sc.orbit, sc.followers, sc.perturbations
    return ModelParams(
        p_orbit=semi_latus_rectum(o.semi_major_axis_m, o.eccentricity),
        e=o.eccentricity,
        inc=o.inclination_rad,
        argp=o.arg_perigee_rad,
        J_l=sc.leader.inertia_kg_m2,
        J_l_inv=inv3(sc.leader.inertia_kg_m2),
        m_f=f.mass_kg,
        J_f=f.inertia_kg_m2,
        J_f_inv=inv3(f.inertia_kg_m2),
        force_lvlh=f.constant_force_lvlh_N,
        torque_fb=f.constant_torque_body_Nm,
        ballistic=pt.drag_coefficient * f.drag_area_m2 / f.mass_kg,
        ballistic_l=pt.drag_coefficient * sc.leader.drag_area_m2 / sc.leader.mass_kg,
        attitude_mode=sc.leader.attitude_mode,
        j2=pt.j2,
        drag=pt.drag,
        atmosphere=pt.atmosphere,
        gravity_gradient=pt.gravity_gradient,
        leader=pt.perturbs_leader,
    )


def absolute_params(sc: Scenario, prm: ModelParams | None = None) -> AbsoluteParams:
    """The absolute model's parameters of ``sc`` (seed 000 eq. 64): ``prm`` (default :func:`model_params`), the
    node, and per body (leader first) mass, inertia and the point $r_{c/o}$ (zero for forms 1 and 2, which are
    about the centre of mass)."""
    from .absolute.engine import AbsoluteParams  # here: the engine imports diffrax, model_params needs none

    prm = model_params(sc) if prm is None else prm
    form = sc.simulation.form
    scale = 1.0 if form in (3, 4) else 0.0
    r_o_c = jnp.concatenate([sc.leader.reference_point_body_m[None], sc.followers.reference_point_body_m])
    return AbsoluteParams(
        model=prm,
        raan=sc.orbit.raan_rad,
        m=jnp.concatenate([sc.leader.mass_kg[None], prm.m_f]),
        J=jnp.concatenate([prm.J_l[None], prm.J_f]),
        J_inv=jnp.concatenate([prm.J_l_inv[None], prm.J_f_inv]),
        r_c_o=-scale * r_o_c,
        form=form,
    )
