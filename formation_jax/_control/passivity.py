r"""Passivity-based tracking of the Slotine-Li kind, using the skew-symmetry of C (seed 002 eqs. 31-33).

Reference velocity $x_r = [v_d - \Lambda_t(p - p_d);\ -\Lambda_r\epsilon_e]$, sliding variable $s = x_2 - x_r$,

$U = M_f\dot x_r + C x_r + D x_1 + n - K_d s$,

so that $M_f\dot s + C s + K_d s = W$ and $V = \tfrac12 s^T M_f s$ has $\dot V = -s^T K_d s + s^T W$
($s^T C s = 0$ because C is skew-symmetric). The gains are the PD ones: $K_d$ = ``kd`` and
$\Lambda = K_p/K_d$ (``kp / kd``), so that $K_d s \approx K_d\dot e + K_p e$ near the target.
$\dot\epsilon_e = \tfrac12(\eta_e I + S(\epsilon_e))\omega$ (the desired frame is fixed in the leader body).
"""

import jax.numpy as jnp

from .._math.linalg import cross, matvec
from .._models.relative.rotation import C_r_times, n_r
from .base import AbstractController, attitude_error


class PassivityController(AbstractController):
    """Slotine-Li passivity-based tracking (fields: :class:`AbstractController`)."""

    def law(self, p, v, q, w, m_f, J_f, J_f_inv, lk, prm, wl_fb, wl_dot_fb):
        lam = self.kp / self.kd
        # translation: v_r = v_d - lam e, v_r' = -lam (v - v_d) (constant v_d)
        v_r = self.velocity_m_s - lam[:3] * (p - self.position_m)
        v_r_dot = -lam[:3] * (v - self.velocity_m_s)
        s_t = v - v_r
        # C_t v_r + D_t p + n_t = -m_f * relative_acceleration(p, v_r), eq. (19)
        model_t = -m_f * lk.relative_acceleration(p, v_r, jnp.zeros_like(p), prm.mu)
        F = m_f * v_r_dot + model_t - self.kd[:3] * s_t
        # rotation: w_r = -lam eps_e, w_r' = -lam * 1/2 (eta_e I + S(eps_e)) w
        q_e = attitude_error(q, self.attitude)
        eta_e, eps_e = q_e[0], q_e[1:]
        w_r = -lam[3:] * eps_e
        eps_dot = 0.5 * (eta_e * w + cross(eps_e, w))
        w_r_dot = -lam[3:] * eps_dot
        s_r = w - w_r
        tau = (matvec(J_f, w_r_dot) + C_r_times(w, wl_fb, J_f, w_r) + n_r(wl_fb, wl_dot_fb, J_f)
               - self.kd[3:] * s_r)
        return F, tau
