r"""Atmospheric drag on the follower with a co-rotating atmosphere (``shared/spec/conventions.md``).

$a = -\tfrac12 \rho(h) (C_d A/m)\, |v_{rel}|\, v_{rel}$, $v_{rel} = v - \omega_E k \times r$,
$h = |r| - R_E$. Frame-free: r, v and k (the Earth's spin axis) in any one set of components, v the
inertial velocity.
"""


from .._constants import OMEGA_EARTH, R_EARTH
from .._math.linalg import cross, safe_norm
from .._math.types import ScalarLike, Vec3
from .atmosphere import density


def drag_acceleration(r: Vec3, v: Vec3, k: Vec3, cd_area_over_mass: ScalarLike,
                      density_fn=density, omega_e: float = OMEGA_EARTH,
                      r_e: float = R_EARTH) -> Vec3:
    """Drag acceleration; ``cd_area_over_mass`` is the ballistic factor $C_d A / m$ [m^2/kg]."""
    v_rel = v - omega_e * cross(k, r)
    h = safe_norm(r) - r_e
    rho = density_fn(h)
    return -0.5 * rho * cd_area_over_mass * safe_norm(v_rel, keepdims=True) * v_rel
