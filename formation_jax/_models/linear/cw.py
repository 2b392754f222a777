r"""The Clohessy-Wiltshire state transition matrix: linear relative motion about a circular leader orbit.

The Hill-Clohessy-Wiltshire equations in the package's LVLH axes (x radial $e_r$, y along-track $e_\theta$,
z orbit normal $e_h$; ``shared/spec/conventions.md``), with $n$ the leader's mean motion,

$\ddot x - 2n\dot y - 3n^2 x = 0,\quad \ddot y + 2n\dot x = 0,\quad \ddot z + n^2 z = 0,$

are seed 002's relative translation (eq. 19) linearised in $p$ for $e = 0$ ($\dot\nu = n$, $\ddot\nu = 0$,
$\mu/r_l^3 = n^2$). Their closed-form solution is that of Clohessy & Wiltshire (1960), "Terminal guidance system
for satellite rendezvous", J. Aerospace Sci. 27(9), 653-658, written as the 6 x 6 matrix of Vallado, Fundamentals of
Astrodynamics and Applications (4th ed., 2013), Sec. 6.8, ("Relative motion"; the source used here), whose x-radial,
y-along-track, z-normal axes are ours. The matrix below was rederived from the equations above; ``tests/test_linear.py``
checks it against the Yamanaka-Ankersen matrix at e = 0.
"""

import jax.numpy as jnp

from ..._math.types import Mat6, ScalarLike


def cw_stm(n: ScalarLike, t: ScalarLike) -> Mat6:
    r"""Clohessy-Wiltshire state transition matrix $\Phi(t)$, $[p(t); v(t)] = \Phi(t)\,[p(0); v(0)]$.

    With $c = \cos nt$, $s = \sin nt$ (Clohessy & Wiltshire 1960; Vallado Sec. 6.8):

    $$\Phi = \begin{bmatrix}
    4 - 3c & 0 & 0 & s/n & 2(1 - c)/n & 0 \\
    6(s - nt) & 1 & 0 & -2(1 - c)/n & (4s - 3nt)/n & 0 \\
    0 & 0 & c & 0 & 0 & s/n \\
    3ns & 0 & 0 & c & 2s & 0 \\
    -6n(1 - c) & 0 & 0 & -2s & 4c - 3 & 0 \\
    0 & 0 & -ns & 0 & 0 & c
    \end{bmatrix}$$

    in LVLH axes (x radial, y along-track, z orbit normal), $v = dp/dt$ as seen in LVLH. A linear reference for
    a circular Keplerian leader: it ignores the eccentricity, J2, drag and any perturbation of the leader, and it
    is first order in the separation. jit-able and differentiable in ``n`` and ``t``.

    Args:
        n: the leader's mean motion $\sqrt{\mu/a^3}$ [rad/s], > 0.
        t: elapsed time [s] (any sign: $\Phi(-t) = \Phi(t)^{-1}$).

    Returns:
        The (6, 6) matrix mapping $[x, y, z, \dot x, \dot y, \dot z]$ at 0 to the same at ``t``.

    Example:
        >>> import formation_jax as fj
        >>> Phi = fj.linear.cw_stm(1.1e-3, 600.0)
        >>> Phi.shape
        (6, 6)
    """
    n = jnp.asarray(n)
    t = jnp.asarray(t)
    nt = n * t
    c, s = jnp.cos(nt), jnp.sin(nt)
    z, o = jnp.zeros_like(nt), jnp.ones_like(nt)
    rows = [
        [4.0 - 3.0 * c, z, z, s / n, 2.0 * (1.0 - c) / n, z],
        [6.0 * (s - nt), o, z, -2.0 * (1.0 - c) / n, (4.0 * s - 3.0 * nt) / n, z],
        [z, z, c, z, z, s / n],
        [3.0 * n * s, z, z, c, 2.0 * s, z],
        [-6.0 * n * (1.0 - c), z, z, -2.0 * s, 4.0 * c - 3.0, z],
        [z, z, -n * s, z, z, c],
    ]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)
