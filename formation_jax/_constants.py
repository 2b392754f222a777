"""Physical constants of the project (``shared/spec/conventions.md``), SI units."""

MU_EARTH = 3.986004418e14
"""Earth gravitational parameter mu [m^3/s^2]."""

R_EARTH = 6378137.0
"""Earth equatorial radius R_E [m]."""

J2_EARTH = 1.08262668e-3
"""Earth's second zonal harmonic J2 [-]."""

OMEGA_EARTH = 7.2921150e-5
"""Earth rotation rate omega_E about ECI z [rad/s]."""
