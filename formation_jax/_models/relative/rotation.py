r"""Relative rotation of the follower body relative to the leader body, seed 002 eq. (28).

$J_f\dot\omega + C_r(\omega)\omega + n_r(\omega) = \Upsilon_d + \Upsilon_a$, with
$\omega = \omega^{fb}_{lb,fb} = \omega^{fb}_{i,fb} - R^{fb}_{lb}\omega^{lb}_{i,lb}$ (eq. 24),

$C_r = J_f S(\omega_l) + S(\omega_l) J_f - S(J_f(\omega + \omega_l))$ with
$\omega_l = R^{fb}_{lb}\omega^{lb}_{i,lb}$ (skew-symmetric), and

$n_r = S(\omega_l) J_f \omega_l + J_f R^{fb}_{lb}\dot\omega^{lb}_{i,lb}$.

The seed's eq. (29) writes the second term of $n_r$ as
$-J_f R^{fb}_{lb} J_l^{-1} S(\omega^{lb}_{i,lb}) J_l\omega^{lb}_{i,lb}$, which is
$J_f R^{fb}_{lb}\dot\omega^{lb}_{i,lb}$ for a torque-free leader ("free" mode). Written with the leader's
angular acceleration it covers both leader attitude modes: for "lvlh" the leader body is fixed in LVLH and
$\dot\omega^{lb}_{i,lb} = R^{lb}_l\ddot\nu e_h$. The first term of eq. (27) uses $\omega_{i,lb}$ (seed typo:
$\omega_{l,lb}$); here it appears as the $J_f S(\cdot)$ term of $C_r$.
"""

import jax.numpy as jnp

from ..._math.linalg import cross, matvec, skew
from ..._math.quaternion import quat_rotate_inverse
from ..._math.types import Mat3, Quat, Vec3


def C_r(w_lb_fb_fb: Vec3, w_i_lb_fb: Vec3, J_f: Mat3) -> Mat3:
    r"""Skew-symmetric $C_r$ of eq. (28); ``w_i_lb_fb`` is $R^{fb}_{lb}\omega^{lb}_{i,lb}$."""
    S_l = skew(w_i_lb_fb)
    return J_f @ S_l + S_l @ J_f - skew(J_f @ (w_lb_fb_fb + w_i_lb_fb))


def n_r(w_i_lb_fb: Vec3, wdot_i_lb_fb: Vec3, J_f: Mat3) -> Vec3:
    r"""$n_r = S(\omega_l)J_f\omega_l + J_f\dot\omega_l$ with $\omega_l = R^{fb}_{lb}\omega^{lb}_{i,lb}$ (eq. 29)."""
    return cross(w_i_lb_fb, matvec(J_f, w_i_lb_fb)) + matvec(J_f, wdot_i_lb_fb)


def C_r_times(w_lb_fb_fb: Vec3, w_i_lb_fb: Vec3, J_f: Mat3, x: Vec3) -> Vec3:
    r"""$C_r x$ without building $C_r$ (eq. 28): $J_f(\omega_l\times x) + \omega_l\times J_f x
    - (J_f(\omega + \omega_l))\times x$, $\omega_l = R^{fb}_{lb}\omega^{lb}_{i,lb}$."""
    return (matvec(J_f, cross(w_i_lb_fb, x)) + cross(w_i_lb_fb, matvec(J_f, x))
            - cross(matvec(J_f, w_lb_fb_fb + w_i_lb_fb), x))


def n_r_free_leader(q_lb_fb: Quat, w_i_lb_lb: Vec3, J_f: Mat3, J_l: Mat3) -> Vec3:
    r"""Eq. (29) as printed, for a torque-free leader:
    $S(R\omega_l)J_f R\omega_l - J_f R J_l^{-1} S(\omega_l) J_l\omega_l$, $R = R^{fb}_{lb}$."""
    wl_fb = quat_rotate_inverse(q_lb_fb, w_i_lb_lb)
    tmp = jnp.linalg.solve(J_l, cross(w_i_lb_lb, J_l @ w_i_lb_lb))
    return cross(wl_fb, J_f @ wl_fb) - J_f @ quat_rotate_inverse(q_lb_fb, tmp)


def leader_angular_acceleration_free(w_i_lb_lb: Vec3, J_l: Mat3, J_l_inv: Mat3) -> Vec3:
    r"""Torque-free Euler equation, $\dot\omega = -J_l^{-1}(\omega\times J_l\omega)$ (seed 002 eq. 20)."""
    return -matvec(J_l_inv, cross(w_i_lb_lb, matvec(J_l, w_i_lb_lb)))


def relative_angular_acceleration(w_lb_fb_fb: Vec3, w_i_lb_fb: Vec3, wdot_i_lb_fb: Vec3,
                                  J_f: Mat3, J_f_inv: Mat3, torque_fb: Vec3) -> Vec3:
    r"""$\dot\omega = J_f^{-1}(\Upsilon - C_r\omega - n_r)$, written with products only:

    $\dot\omega = J_f^{-1}(\tau^{fb} - \omega_f\times J_f\omega_f) + \omega\times\omega_l - \dot\omega_l$,
    $\omega_f = \omega + \omega_l$, $\omega_l = R^{fb}_{lb}\omega^{lb}_{i,lb}$,
    $\dot\omega_l = R^{fb}_{lb}\dot\omega^{lb}_{i,lb}$
    (eqs. 22, 24-26; equal to eq. (28) term by term). ``torque_fb`` is the follower's own torque
    $\tau^{fb}$; the leader contributes through $\dot\omega_l$.
    """
    w_f = w_lb_fb_fb + w_i_lb_fb
    return (matvec(J_f_inv, torque_fb - cross(w_f, matvec(J_f, w_f)))
            + cross(w_lb_fb_fb, w_i_lb_fb) - wdot_i_lb_fb)
