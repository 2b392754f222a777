"""Unit quaternions, scalar first, Hamilton product (``shared/spec/conventions.md``).

$q = [\\eta, \\epsilon_1, \\epsilon_2, \\epsilon_3]$. $q_{a,b}$ is the orientation of frame b relative to
frame a and $R(q_{a,b}) = I + 2\\eta S(\\epsilon) + 2 S(\\epsilon)^2 = R^a_b$ maps b-components into
a-components. Composition $q_{a,c} = q_{a,b} * q_{b,c}$; kinematics
$\\dot q_{a,b} = T(q)\\,\\omega^b_{a,b} = \\tfrac12 A(\\omega^b_{a,b})\\, q$ (seed 002 eqs. (4)-(5)).

All functions accept a trailing axis of length 4 (quaternions) or 3 (vectors) and broadcast over any
leading axes.
"""

import jax.numpy as jnp
from jaxtyping import Array, Float

from .linalg import cross, safe_norm, skew
from .types import Mat3, Mat4, Quat, Scalar, Vec3


def quat_multiply(a: Quat, b: Quat) -> Quat:
    """Hamilton product $a * b = [\\eta_a\\eta_b - \\epsilon_a\\cdot\\epsilon_b,
    \\eta_a\\epsilon_b + \\eta_b\\epsilon_a + \\epsilon_a\\times\\epsilon_b]$."""
    eta_a, eps_a = a[..., :1], a[..., 1:]
    eta_b, eps_b = b[..., :1], b[..., 1:]
    eta = eta_a * eta_b - jnp.sum(eps_a * eps_b, axis=-1, keepdims=True)
    eps = eta_a * eps_b + eta_b * eps_a + cross(eps_a, eps_b)
    return jnp.concatenate([eta, eps], axis=-1)


def quat_conjugate(q: Quat) -> Quat:
    """Conjugate $\\bar q = [\\eta, -\\epsilon]$ (the inverse of a unit quaternion)."""
    return jnp.concatenate([q[..., :1], -q[..., 1:]], axis=-1)


def quat_normalize(q: Quat) -> Quat:
    """Scale to unit norm."""
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def quat_canonical(q: Quat) -> Quat:
    """The unit quaternion of the same attitude with $\\eta \\geq 0$ (the sign files use)."""
    q = quat_normalize(q)
    return jnp.where(q[..., :1] < 0.0, -q, q)


def quat_to_matrix(q: Quat) -> Mat3:
    """Rotation matrix $R(q) = I + 2\\eta S(\\epsilon) + 2 S(\\epsilon)^2$, so $R(q_{a,b}) = R^a_b$."""
    eta = q[..., 0, None, None]
    S = skew(q[..., 1:])
    eye = jnp.broadcast_to(jnp.eye(3, dtype=q.dtype), S.shape)
    return eye + 2.0 * eta * S + 2.0 * S @ S


def quat_rotate(q: Quat, v: Vec3) -> Vec3:
    """$R(q) v$ without forming the matrix: $v + 2\\eta(\\epsilon\\times v) + 2\\epsilon\\times(\\epsilon\\times v)$."""
    eta, eps = q[..., :1], q[..., 1:]
    t = cross(eps, v)
    return v + 2.0 * eta * t + 2.0 * cross(eps, t)


def quat_rotate_inverse(q: Quat, v: Vec3) -> Vec3:
    """$R(q)^T v$ without forming the matrix."""
    return quat_rotate(quat_conjugate(q), v)


def quat_from_matrix(R: Mat3) -> Quat:
    """Unit quaternion with $R(q) = R$ and $\\eta \\geq 0$ (Shepperd's method, branch-safe under jit).

    All four candidate formulas are evaluated and the best-conditioned one is kept.
    """
    R = jnp.asarray(R)
    r00, r11, r22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = r00 + r11 + r22
    # 4 eta^2, 4 eps_k^2 candidates
    cands = jnp.stack([1.0 + tr, 1.0 + 2 * r00 - tr, 1.0 + 2 * r11 - tr, 1.0 + 2 * r22 - tr], axis=-1)
    k = jnp.argmax(cands, axis=-1)
    s = jnp.sqrt(jnp.maximum(jnp.max(cands, axis=-1), 1e-300))  # = 2 |component k|
    d21 = R[..., 2, 1] - R[..., 1, 2]
    d02 = R[..., 0, 2] - R[..., 2, 0]
    d10 = R[..., 1, 0] - R[..., 0, 1]
    s01 = R[..., 0, 1] + R[..., 1, 0]
    s02 = R[..., 0, 2] + R[..., 2, 0]
    s12 = R[..., 1, 2] + R[..., 2, 1]
    q0 = jnp.stack([s * s, d21, d02, d10], axis=-1)
    q1 = jnp.stack([d21, s * s, s01, s02], axis=-1)
    q2 = jnp.stack([d02, s01, s * s, s12], axis=-1)
    q3 = jnp.stack([d10, s02, s12, s * s], axis=-1)
    allq = jnp.stack([q0, q1, q2, q3], axis=-2) / (2.0 * s[..., None, None])
    q = jnp.take_along_axis(allq, k[..., None, None], axis=-2)[..., 0, :]
    return quat_canonical(q)


def quat_T(q: Quat) -> Float[Array, "4 3"]:
    """$T(q) = \\tfrac12 [-\\epsilon^T;\\ \\eta I + S(\\epsilon)]$ (4 x 3), seed 002 eq. (4)."""
    eta = q[..., 0, None, None]
    eps = q[..., 1:]
    eye = jnp.eye(3, dtype=q.dtype)
    lower = eta * eye + skew(eps)
    return 0.5 * jnp.concatenate([-eps[..., None, :], lower], axis=-2)


def quat_A(w: Vec3) -> Mat4:
    """$A(\\omega) = [[0, -\\omega^T], [\\omega, -S(\\omega)]]$, skew-symmetric, seed 002 eq. (5)."""
    top = jnp.concatenate([jnp.zeros_like(w[..., :1]), -w], axis=-1)[..., None, :]
    bottom = jnp.concatenate([w[..., :, None], -skew(w)], axis=-1)
    return jnp.concatenate([top, bottom], axis=-2)


def quat_derivative(q: Quat, w: Vec3, stabilization: float = 0.0) -> Quat:
    """Kinematics $\\dot q = T(q)\\,\\omega + \\tfrac{k}{2}(1 - q^T q)\\, q$.

    The second term (gain $k$ = ``stabilization``, in 1/s) vanishes on the unit sphere and pulls an
    integrated quaternion back to unit norm, so truncation errors do not accumulate as norm drift.
    Computed with products only (no matrices).
    """
    eta, eps = q[..., :1], q[..., 1:]
    deta = -0.5 * jnp.sum(eps * w, axis=-1, keepdims=True)
    deps = 0.5 * (eta * w + cross(eps, w))
    dq = jnp.concatenate([deta, deps], axis=-1)
    if stabilization:
        dq = dq + 0.5 * stabilization * (1.0 - jnp.sum(q * q, axis=-1, keepdims=True)) * q
    return dq


def attitude_error_angle(q1: Quat, q2: Quat) -> Scalar:
    """Angle between two attitudes, $2\\,\\mathrm{asin}(|\\mathrm{vec}(\\bar q_1 * q_2)|)$, in [0, pi]."""
    dq = quat_multiply(quat_conjugate(q1), q2)
    dq = dq / jnp.linalg.norm(dq, axis=-1, keepdims=True)
    return 2.0 * jnp.arcsin(jnp.clip(safe_norm(dq[..., 1:]), 0.0, 1.0))


def quat_to_euler(q: Quat) -> Vec3:
    """Roll-pitch-yaw angles [phi, theta, psi] (z-y-x sequence, $R = R_z(\\psi)R_y(\\theta)R_x(\\phi)$).

    For plotting only: singular at theta = +-90 deg.
    """
    eta, e1, e2, e3 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    phi = jnp.arctan2(2.0 * (eta * e1 + e2 * e3), 1.0 - 2.0 * (e1 * e1 + e2 * e2))
    theta = jnp.arcsin(jnp.clip(2.0 * (eta * e2 - e3 * e1), -1.0, 1.0))
    psi = jnp.arctan2(2.0 * (eta * e3 + e1 * e2), 1.0 - 2.0 * (e2 * e2 + e3 * e3))
    return jnp.stack([phi, theta, psi], axis=-1)


def quat_from_rotation_vector(phi: Vec3) -> Quat:
    """Quaternion of a rotation by angle $|\\phi|$ about $\\phi/|\\phi|$ (smooth at zero)."""
    angle = safe_norm(phi, keepdims=True)
    half = 0.5 * angle
    # sin(half)/angle with its series near zero
    small = angle < 1e-8
    safe = jnp.where(small, 1.0, angle)
    sinc = jnp.where(small, 0.5 - angle**2 / 48.0, jnp.sin(half) / safe)
    return jnp.concatenate([jnp.cos(half), sinc * phi], axis=-1)
