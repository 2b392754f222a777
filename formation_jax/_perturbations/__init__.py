"""Perturbations acting on the follower: J2, drag (with its atmosphere) and gravity-gradient torque."""

from .atmosphere import ATMOSPHERES as ATMOSPHERES
from .atmosphere import density as density
from .atmosphere import log_density as log_density
from .drag import drag_acceleration as drag_acceleration
from .gravity_gradient import gravity_gradient_torque as gravity_gradient_torque
from .j2 import j2_acceleration as j2_acceleration
from .j2 import j2_potential as j2_potential
