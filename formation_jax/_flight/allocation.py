r"""Allocation: a commanded body force (and torque) as non-negative thruster forces, a commanded torque as wheel
torques (``shared/spec/conventions.md``, "Flight software").

**Thrusters.** Thruster $j$ pushes the spacecraft with $f_j \ge 0$ along its unit direction $d_j$ (body) from
$r_j$ (body, from the centre of mass): body force $D f$, torque $(r\times D) f$ with $D = [d_1 \dots d_J]$. The
allocation solves $A f = u$ with $A = [D; \; w\,(r\times D)]$ and $u = [F_b; \; w\,\tau_b]$ in the least-squares
sense with the smallest $|f|$ and $f \ge 0$, the active-set method of Basilisk's ``thrForceMapping``: $f = A^+ u$
over the thrusters still in the set; those with $f_j \le 0$ leave it and the pseudo-inverse is taken again
($J$ rounds at most; for pairs of opposed thrusters one round removes the pushing-the-wrong-way half). Then, if
any $f_j$ exceeds its maximum thrust, every $f_j$ is scaled by the same factor (the direction of the commanded
force is kept, its magnitude saturates). $w = 1$ where the follower's torque goes to its thrusters (no wheels, and
thrusters that can make a torque), else $w = 0$ and the force alone is allocated.

**Wheels.** Wheel $w$ with unit axis $a_w$ exerts $-u_w a_w$ on the body when its motor applies $u_w$ to it
($\dot h_w = u_w$). The commanded torque is $\tau_b = -A_w u$, $u = -A_w^+ \tau_b$ (the smallest $|u|$), each $u_w$
clipped to $\pm$ its maximum torque.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .._math.linalg import cross


def thruster_forces(force_fb, torque_fb, position_m, direction, max_thrust_N, present, torque_weight):
    r"""Non-negative thruster forces (J,) for one follower's commanded body force and torque (module docstring).

    Args:
        force_fb, torque_fb: (3,) commanded force and torque, follower body components.
        position_m, direction: (J, 3) the thrusters' positions and unit directions (body).
        max_thrust_N: (J,) their maximum thrusts; ``present``: (J,) 1 for a thruster, 0 for padding.
        torque_weight: () 1: allocate the torque too, 0: the force alone.
    """
    D = direction.T  # (3, J)
    M = cross(position_m, direction).T * torque_weight  # (3, J): torque per unit force
    A = jnp.concatenate([D, M], axis=0)  # (6, J)
    u = jnp.concatenate([force_fb, torque_fb * torque_weight])
    J = direction.shape[0]

    def solve(mask):
        f = jnp.linalg.pinv(A * mask[None, :]) @ u
        return f * mask

    def round_(_, mask):
        return jnp.where(solve(mask) > 0.0, mask, 0.0)

    mask = jax.lax.fori_loop(0, max(J - 1, 0), round_, present)
    f = jnp.maximum(solve(mask), 0.0)
    over = jnp.max(jnp.where(present > 0, f / jnp.where(present > 0, max_thrust_N, 1.0), 0.0), initial=0.0)
    return f / jnp.maximum(over, 1.0)


def wheel_torques(torque_fb, axis, max_torque_Nm, present):
    r"""Motor torques (W,) of one follower's wheels for the commanded body torque (module docstring)."""
    A = (axis * present[:, None]).T  # (3, W)
    u = -(jnp.linalg.pinv(A) @ torque_fb)
    return jnp.clip(u, -max_torque_Nm, max_torque_Nm) * present
