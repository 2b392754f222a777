r"""The smooth exponential atmosphere of ``shared/spec/conventions.md``.

Base altitudes and densities of Vallado's Table 8-4 (0 to 1000 km). $\ln\rho$ is interpolated between
them by the monotone piecewise cubic Hermite interpolant (PCHIP, the slopes of
``scipy.interpolate.PchipInterpolator`` for the points $(h_k, \ln\rho_k)$) and continued linearly with the
end slopes below 0 km and above 1000 km, so $\ln\rho$ is $C^1$ in altitude: adaptive step control,
finite differences and gradients see no kinks. The slopes are constants computed once with numpy.
"""

import jax.numpy as jnp
import numpy as np

from .._math.types import Scalar, ScalarLike

_TABLE_KM_RHO = np.array(
    [
        (0, 1.225), (25, 3.899e-2), (30, 1.774e-2), (40, 3.972e-3), (50, 1.057e-3),
        (60, 3.206e-4), (70, 8.770e-5), (80, 1.905e-5), (90, 3.396e-6), (100, 5.297e-7),
        (110, 9.661e-8), (120, 2.438e-8), (130, 8.484e-9), (140, 3.845e-9), (150, 2.070e-9),
        (180, 5.464e-10), (200, 2.789e-10), (250, 7.248e-11), (300, 2.418e-11), (350, 9.518e-12),
        (400, 3.725e-12), (450, 1.585e-12), (500, 6.967e-13), (600, 1.454e-13), (700, 3.614e-14),
        (800, 1.170e-14), (900, 5.245e-15), (1000, 3.019e-15),
    ],
    dtype=np.float64,
)

BASE_ALTITUDES_M = _TABLE_KM_RHO[:, 0] * 1e3
"""Base altitudes h_k [m]."""
BASE_DENSITIES = _TABLE_KM_RHO[:, 1]
"""Base densities rho_k [kg/m^3]."""


def _pchip_slopes(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Fritsch-Carlson / Fritsch-Butland slopes exactly as scipy's ``PchipInterpolator`` computes them."""
    h = np.diff(x)
    delta = np.diff(y) / h
    d = np.zeros_like(y)
    for k in range(1, len(x) - 1):
        if delta[k - 1] * delta[k] <= 0.0:
            d[k] = 0.0
        else:
            w1 = 2.0 * h[k] + h[k - 1]
            w2 = h[k] + 2.0 * h[k - 1]
            d[k] = (w1 + w2) / (w1 / delta[k - 1] + w2 / delta[k])

    def edge(h0, h1, m0, m1):
        dd = ((2.0 * h0 + h1) * m0 - h0 * m1) / (h0 + h1)
        if np.sign(dd) != np.sign(m0):
            return 0.0
        if np.sign(m0) != np.sign(m1) and abs(dd) > abs(3.0 * m0):
            return 3.0 * m0
        return dd

    d[0] = edge(h[0], h[1], delta[0], delta[1])
    d[-1] = edge(h[-1], h[-2], delta[-1], delta[-2])
    return d


_LOG_RHO = np.log(BASE_DENSITIES)
LOG_DENSITY_SLOPES = _pchip_slopes(BASE_ALTITUDES_M, _LOG_RHO)
"""d ln(rho)/dh at the base altitudes [1/m] (PCHIP slopes)."""


def _segment_polynomials(x: np.ndarray, y: np.ndarray, d: np.ndarray) -> np.ndarray:
    r"""Per segment $[x_k, x_{k+1}]$, the cubic Hermite interpolant of $(x, y)$ with slopes $d$ as a polynomial in
    $u = h - x_k$: rows $(x_k, c_0, c_1, c_2, c_3)$, $y(h) = c_0 + u\,(c_1 + u\,(c_2 + u\,c_3))$ (the Hermite basis
    expanded once with numpy: $c_0 = y_k$, $c_1 = d_k$, $c_2 = (3 m_k - 2 d_k - d_{k+1})/\Delta_k$,
    $c_3 = (d_k + d_{k+1} - 2 m_k)/\Delta_k^2$ with $m_k$ the secant slope)."""
    dx = np.diff(x)
    m = np.diff(y) / dx
    c2 = (3.0 * m - 2.0 * d[:-1] - d[1:]) / dx
    c3 = (d[:-1] + d[1:] - 2.0 * m) / dx**2
    return np.stack([x[:-1], y[:-1], d[:-1], c2, c3], axis=-1)


_SEGMENTS = _segment_polynomials(BASE_ALTITUDES_M, _LOG_RHO, LOG_DENSITY_SLOPES)


def log_density(h: ScalarLike) -> Scalar:
    r"""$\ln\rho(h)$, $C^1$ piecewise cubic Hermite in altitude h [m], linear outside the table."""
    h = jnp.asarray(h)
    xk = jnp.asarray(BASE_ALTITUDES_M)
    n = xk.shape[0]
    # the segment: the number of base altitudes <= h, less one (searchsorted's side="right"), counted by comparing
    # with all of them: a third of the cost of searchsorted's binary search under vmap, the same index
    i = jnp.clip(jnp.sum(h[..., None] >= xk, axis=-1) - 1, 0, n - 2)
    # its polynomial in one gather of one row (six gathers of the Hermite form's ends cost a third more of the
    # batched density, benchmarks/README.md; the same function to rounding)
    row = jnp.asarray(_SEGMENTS)[i]
    u = h - row[..., 0]
    inside = row[..., 1] + u * (row[..., 2] + u * (row[..., 3] + u * row[..., 4]))
    below = _LOG_RHO[0] + LOG_DENSITY_SLOPES[0] * (h - BASE_ALTITUDES_M[0])
    above = _LOG_RHO[-1] + LOG_DENSITY_SLOPES[-1] * (h - BASE_ALTITUDES_M[-1])
    return jnp.where(h < BASE_ALTITUDES_M[0], below, jnp.where(h > BASE_ALTITUDES_M[-1], above, inside))


def density(h: ScalarLike) -> Scalar:
    """Atmospheric density rho(h) [kg/m^3] at altitude h [m] ("exponential" model)."""
    return jnp.exp(log_density(h))


ATMOSPHERES = {"exponential": density}
"""Registered atmosphere models by name (the scenario key ``perturbations.atmosphere``)."""
