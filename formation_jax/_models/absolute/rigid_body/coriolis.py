r"""Spatial Coriolis dyadics of one rigid body (seed 000, eqs. 48-58).

Each form of the equations of motion reads $M_i \dot V + C_i V = F$ (eqs. 48-51). The product
$C_i V$ is unique, the dyadic $C_i$ is not. For tracking control (Slotine and Li) one wants a
choice that makes $\dot M_i - 2 C_i$ skew-symmetric, where $\dot M_i$ is the time derivative of
the component matrix of $M_i$ in the frame whose derivative the form uses:

- body-derivative forms (2, 4), body components: $\dot M = {}^B\dot M = 0$, so the property
  holds exactly when $C$ itself is skew-symmetric (the seed's Proposition 2 is true here);
- inertial forms (1, 3), inertial components: $\dot M = [\Omega] M - M [\Omega]$
  (`spatial_inertia_rate`, eq. 12), which is symmetric and non-zero, so no skew-symmetric C can
  have the property; the condition is $C + C^T = \dot M$.

The functions are coordinate-free: they return components in the frame their (vector and
dyadic) inputs are given in, all in one frame. For an inertial form pass the inertial components
$J = R J_b R^T$, $r = R r_b$.

Corrections to the seed (where the paper and the physics disagree, the physics is implemented;
the tests verify every statement numerically):

- $[\omega] J - J [\omega]$ is *symmetric* (a commutator of a skew and a symmetric matrix),
  not skew-symmetric. Hence $C_1$ of eq. 52 (which equals ${}^N\dot M_c$) is symmetric,
  $\dot M_c - 2 C_1 = -\dot M_c$ is not skew-symmetric, and eqs. 54 and 55 as printed are not
  skew-symmetric. The proof of Proposition 2 claims ${}^N\dot M = -{}^N\dot M^T$; in fact
  ${}^N\dot M$ is symmetric.
- `coriolis_c2_ss` and `coriolis_c4_ss` replace the top-left block $[\omega] J - J[\omega]$ of
  eqs. 54-55 by $-[J \omega]$: skew-symmetric, with the same product ($-[J\omega]\omega =
  [\omega] J \omega$, the step the seed itself takes from eq. 56 to eq. 57).
- `coriolis_c1_ss` and `coriolis_c3_ss` are the choices for the inertial forms with
  $\dot M - 2C$ skew: $C_1^{ss} = \mathrm{diag}([\omega] J_c, 0)$ and
  $C_3^{ss} = T^T M_c \dot T + T^T C_1^{ss} T$ (eq. 30 with $C_1^{ss}$ for $C_1$).
- Eq. 39 prints an extra $+ m [r][r][\omega]$ in the top-left block of $C_4$; eq. 38
  ($C_4 = C_3 + M_o [\Omega]$) does not give it. It multiplies $\omega$ to zero, so $C_4 V$ is
  unaffected; `coriolis_c4` follows eq. 38.
- Eq. 46 prints $C_4 = -[\Omega_V] M_o$; the sign is + (`coriolis_c4_lie`).

Notation: $[a]$ is the cross-product matrix (`skew`), $r = r_{c/o}$ runs from the reference
point o to the centre of mass c, $J_o = J_c - m [r]^2$.

Reference: seed 000 (Ploen, Hadaegh, Scharf), eqs. 15-16, 21-22, 30-33, 38-39, 46, 52-58.
"""

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from ...._math.linalg import cross
from .spatial import (
    inertia_about_point,
    skew,
    spatial_inertia_com,
    spatial_inertia_point,
    spatial_omega,
    spatial_omega_v,
    transfer,
)

Scalar = Float[ArrayLike, ""]
Vec3 = Float[Array, "3"]
Mat3 = Float[Array, "3 3"]
Mat6 = Float[Array, "6 6"]


def _blocks(a: Mat3, b: Mat3, c: Mat3, d: Mat3) -> Mat6:
    return jnp.block([[a, b], [c, d]])


def coriolis_c1(m: Scalar, J_c: Mat3, omega: Vec3) -> Mat6:
    r"""$C_1 = {}^N\dot M_c = [\Omega] M_c - M_c [\Omega]$ (seed 000, eqs. 15-16, 52).

    $$C_1 = \begin{bmatrix} [\omega] J_c - J_c [\omega] & 0 \\ 0 & 0 \end{bmatrix}$$

    For form 1 (centre of mass, inertial derivatives; inertial components). This matrix is
    symmetric, not skew-symmetric as the seed states after eq. 52, and $\dot M_c - 2 C_1$ is not
    skew-symmetric; see `coriolis_c1_ss`.
    """
    M = spatial_inertia_com(m, J_c)
    Om = spatial_omega(omega)
    return Om @ M - M @ Om  # eq. 16


def coriolis_c1_ss(m: Scalar, J_c: Mat3, omega: Vec3) -> Mat6:
    r"""A choice of $C_1$ with ${}^N\dot M_c - 2 C_1$ skew-symmetric (corrects seed 000, eq. 52).

    $$C_1^{ss} = \begin{bmatrix} [\omega] J_c & 0 \\ 0 & 0 \end{bmatrix}$$

    Same product as eq. 52, $C_1^{ss} V_c = [[\omega] J_c \omega; 0]$, and
    $C_1^{ss} + C_1^{ss\,T} = [\omega] J_c - J_c [\omega] = {}^N\dot M_c$. Inertial components.
    """
    del m
    J_c = jnp.asarray(J_c)
    zero = jnp.zeros_like(J_c)
    return _blocks(skew(omega) @ J_c, zero, zero, zero)


def coriolis_c2(m: Scalar, J_c: Mat3, omega: Vec3) -> Mat6:
    r"""$C_2 = C_1 + M_c [\Omega] = [\Omega] M_c$ (seed 000, eqs. 21-22, 53).

    $$C_2 = \begin{bmatrix} [\omega] J_c & 0 \\ 0 & m [\omega] \end{bmatrix}$$

    For form 2 (centre of mass, body derivatives; body components). Not skew-symmetric.
    """
    return spatial_omega(omega) @ spatial_inertia_com(m, J_c)  # eq. 22


def coriolis_c2_ss(m: Scalar, J_c: Mat3, omega: Vec3) -> Mat6:
    r"""Skew-symmetric $C_2$ for form 2 (corrects seed 000, eq. 54).

    $$C_2^{ss} = \begin{bmatrix} -[J_c \omega] & 0 \\ 0 & m [\omega] \end{bmatrix}$$

    The seed's eq. 54 has $[\omega] J_c - J_c [\omega]$ (symmetric) in the top-left block.
    Same product as eq. 53; body components, where $\dot M_c = 0$, so
    $\dot M_c - 2 C_2^{ss} = -2 C_2^{ss}$ is skew-symmetric.
    """
    W = skew(omega)
    zero = jnp.zeros_like(W)
    return _blocks(-skew(J_c @ omega), zero, zero, m * W)  # eq. 54 (corrected)


def coriolis_c3(m: Scalar, J_c: Mat3, r_c_o: Vec3, omega: Vec3) -> Mat6:
    r"""$C_3 = T^T M_c \dot T + T^T C_1 T$ (seed 000, eqs. 30, 32-33).

    $$C_3 = \begin{bmatrix} [\omega] J_c - J_c [\omega] - m [r][\omega][r] + m [r][r][\omega]
    & 0 \\ -m [\omega][r] + m [r][\omega] & 0 \end{bmatrix}$$

    For form 3 (body point o, inertial derivatives; inertial components).
    """
    W = skew(omega)
    Sr = skew(r_c_o)
    J_c = jnp.asarray(J_c)
    top = W @ J_c - J_c @ W - m * (Sr @ W @ Sr) + m * (Sr @ Sr @ W)  # eq. 33
    bottom = -m * (W @ Sr) + m * (Sr @ W)  # eq. 33
    zero = jnp.zeros_like(W)
    return _blocks(top, zero, bottom, zero)


def coriolis_c3_ss(m: Scalar, J_c: Mat3, r_c_o: Vec3, omega: Vec3) -> Mat6:
    r"""A choice of $C_3$ with ${}^N\dot M_o - 2 C_3$ skew-symmetric.

    $C_3^{ss} = T^T M_c \dot T + T^T C_1^{ss} T$ (eq. 30 with `coriolis_c1_ss`), with
    $\dot T = [\Omega] T - T [\Omega]$ (eq. 32):

    $$C_3^{ss} = \begin{bmatrix} [\omega] J_c - m [r][\omega][r] + m [r][r][\omega] & 0 \\
    -m [\omega][r] + m [r][\omega] & 0 \end{bmatrix}$$

    Then $\dot M_o - 2 C_3^{ss} = (\dot T^T M_c T - T^T M_c \dot T)
    + T^T (\dot M_c - 2 C_1^{ss}) T$ is skew-symmetric. Inertial components.
    """
    W = skew(omega)
    Sr = skew(r_c_o)
    top = W @ jnp.asarray(J_c) - m * (Sr @ W @ Sr) + m * (Sr @ Sr @ W)
    bottom = -m * (W @ Sr) + m * (Sr @ W)
    zero = jnp.zeros_like(W)
    return _blocks(top, zero, bottom, zero)


def coriolis_c4(m: Scalar, J_c: Mat3, r_c_o: Vec3, omega: Vec3) -> Mat6:
    r"""$C_4 = C_3 + M_o [\Omega]$ (seed 000, eqs. 38-39).

    $$C_4 = \begin{bmatrix} [\omega] J_c - m [r][\omega][r] & m [r][\omega] \\
    -m [\omega][r] & m [\omega] \end{bmatrix}$$

    For form 4 (body point o, body derivatives; body components). Eq. 39 as printed has an extra
    $+ m [r][r][\omega]$ in the top-left block, which eq. 38 does not produce (it does not
    change $C_4 V_o$). Not skew-symmetric.
    """
    return coriolis_c3(m, J_c, r_c_o, omega) + spatial_inertia_point(m, J_c, r_c_o) @ spatial_omega(omega)  # eq. 38


def coriolis_c4_ss(m: Scalar, J_c: Mat3, r_c_o: Vec3, omega: Vec3) -> Mat6:
    r"""Skew-symmetric $C_4$ for form 4 (corrects seed 000, eq. 55).

    $$C_4^{ss} = \begin{bmatrix} -[J_o \omega] & m [r][\omega] \\
    -m [\omega][r] & m [\omega] \end{bmatrix}$$

    The seed's eq. 55 has $[\omega] J_o - J_o [\omega]$ (symmetric) in the top-left block.
    Same product as eqs. 39-41. Body components ($\dot M_o = 0$).
    """
    W = skew(omega)
    Sr = skew(r_c_o)
    J_o = inertia_about_point(m, J_c, r_c_o)
    return _blocks(-skew(J_o @ omega), m * (Sr @ W), -m * (W @ Sr), m * W)  # eq. 55 (corrected)


def coriolis_c4_fossen(m: Scalar, J_c: Mat3, r_c_o: Vec3, omega: Vec3, v_o: Vec3) -> Mat6:
    r"""Skew-symmetric $C_4$ of Fossen's type (seed 000, eq. 58).

    $$C_4^{ss} = \begin{bmatrix} -[J_o \omega] + m [v_o \times r] &
    -m [\omega \times r] - m [v_o] \\ -m [\omega \times r] - m [v_o] & 0 \end{bmatrix}$$

    Skew-symmetric as printed; same product as eqs. 39-41 (Proposition 3). Body components.
    """
    r_c_o = jnp.asarray(r_c_o)
    J_o = inertia_about_point(m, J_c, r_c_o)
    off = -m * skew(cross(omega, r_c_o)) - m * skew(v_o)  # eq. 58
    top = -skew(J_o @ omega) + m * skew(cross(v_o, r_c_o))  # eq. 58
    return _blocks(top, off, off, jnp.zeros_like(off))


def coriolis_c4_lie(m: Scalar, J_c: Mat3, r_c_o: Vec3, omega: Vec3, v_o: Vec3) -> Mat6:
    r"""$C_4 = [\Omega_V] M_o$, the Lie-group form (seed 000, eqs. 45-47; sign corrected).

    The seed's eq. 46 prints $-[\Omega_V] M_o$. Same product as eqs. 39-41; not
    skew-symmetric. Body components.
    """
    return spatial_omega_v(omega, v_o) @ spatial_inertia_point(m, J_c, r_c_o)  # eq. 46


def coriolis_c3_from_transfer(m: Scalar, J_c: Mat3, r_c_o: Vec3, omega: Vec3, C_1: Mat6) -> Mat6:
    r"""$C_3 = T^T M_c \dot T + T^T C_1 T$ for a given choice $C_1$ (seed 000, eq. 30).

    $\dot T = [\Omega] T - T [\Omega]$ since ${}^B\dot T = 0$ (eq. 32). With `coriolis_c1` it
    gives `coriolis_c3`; with `coriolis_c1_ss`, `coriolis_c3_ss`. Inertial components.
    """
    T = transfer(r_c_o)
    Om = spatial_omega(omega)
    T_dot = Om @ T - T @ Om  # eq. 32
    return T.T @ spatial_inertia_com(m, J_c) @ T_dot + T.T @ C_1 @ T  # eq. 30
