"""formation-jax: differentiable 6DOF leader-follower spacecraft formation simulation in JAX.

Float64: the package needs ``jax.config.update("jax_enable_x64", True)`` (or ``JAX_ENABLE_X64=1``)
before use; :func:`load_scenario` and :func:`simulate` refuse to run in float32 with an error that says
so. The ``formation-jax`` command enables it itself.

Speed on the CPU: importing the package adds two options to ``XLA_FLAGS`` (before JAX creates its backends):
XLA compiles diffrax's small while loops into single kernels, several times faster for formation solves, and
(jaxlib 0.10) emits them with its faster-compiling elemental emitters; see :mod:`formation_jax._xla_flags`
(``FORMATION_JAX_KEEP_XLA_FLAGS=1`` opts out).
"""

from ._cli import early as _early

_early.start()  # the formation-jax command's figure processes, importing matplotlib beside JAX's import

from . import _xla_flags

_xla_flags.apply()

import importlib.metadata
from typing import TYPE_CHECKING

from . import _perturbations as perturbations
from . import actuators as actuators
from . import plots
from ._cache import enable_compilation_cache as enable_compilation_cache
from ._campaigns.checkpoint import CheckpointMismatch as CheckpointMismatch
from ._campaigns.dispersion import Dispersion as Dispersion
from ._campaigns.dispersion import MonteCarlo as MonteCarlo
from ._control import AbstractController as AbstractController
from ._control import PassivityController as PassivityController
from ._control import PDController as PDController
from ._control import attitude_error as attitude_error
from ._io.oem import write_oem as write_oem
from ._io.oem import write_oems as write_oems
from ._io.trajectory import Trajectory as Trajectory
from ._io.trajectory import read_csv as read_csv
from ._math import quaternion
from ._models.absolute import rigid_body
from ._models.params import model_params as model_params
from ._models.relative import namespace as relative
from ._models.relative.dynamics import FormationState as FormationState
from ._models.relative.dynamics import LeaderKinematics as LeaderKinematics
from ._models.relative.dynamics import ModelParams as ModelParams
from ._models.relative.dynamics import formation_vector_field as formation_vector_field
from ._models.relative.dynamics import initial_state as initial_state
from ._models.relative.dynamics import leader_kinematics as leader_kinematics
from ._models.relative.matrices import C_6dof as C_6dof
from ._models.relative.matrices import D_6dof as D_6dof
from ._models.relative.matrices import Lambda as Lambda
from ._models.relative.matrices import M_f as M_f
from ._models.relative.matrices import model_6dof as model_6dof
from ._models.relative.matrices import n_6dof as n_6dof
from ._models.relative.rotation import C_r as C_r
from ._models.relative.rotation import n_r as n_r
from ._models.relative.translation import C_t as C_t
from ._models.relative.translation import D_t as D_t
from ._models.relative.translation import n_t as n_t
from ._models.relative_eci import matrices as model_eci
from ._orbit import kepler as orbit
from ._orbit.roe import passive_safety_margin as passive_safety_margin
from ._orbit.roe import roe as roe
from ._scenario import Followers as Followers
from ._scenario import Leader as Leader
from ._scenario import Orbit as Orbit
from ._scenario import Perturbations as Perturbations
from ._scenario import Scenario as Scenario
from ._scenario import ScenarioError as ScenarioError
from ._scenario import Simulation as Simulation
from ._scenario import Tuning as Tuning
from ._scenario import load_scenario as load_scenario
from ._scenario import scenario_from_dict as scenario_from_dict

_LAZY = {
    "DiscreteAdjoint": "._solve.adjoint",
    "MonteCarloResult": "._campaigns.montecarlo",
    "linear": "._models.linear.namespace",
    "monte_carlo": "._campaigns.montecarlo",
    "simulate": "._solve.simulate",
    "state_transition_matrix": "._solve.stm",
    "tracking_cost": "._campaigns.cost",
    "tune": "._campaigns.tuning",
}
"""What needs diffrax (or optax) at import, imported on first use (PEP 562): ``import formation_jax`` then costs no
diffrax import, nor does a command that reads its programs back from the cache and so traces nothing."""

if TYPE_CHECKING:  # what the lazy names are, for type checkers and editors
    from ._campaigns.cost import tracking_cost as tracking_cost
    from ._campaigns.montecarlo import MonteCarloResult as MonteCarloResult
    from ._campaigns.montecarlo import monte_carlo as monte_carlo
    from ._campaigns.tuning import tune as tune
    from ._models.linear import namespace as linear
    from ._solve.adjoint import DiscreteAdjoint as DiscreteAdjoint
    from ._solve.simulate import simulate as simulate
    from ._solve.stm import state_transition_matrix as state_transition_matrix


def __getattr__(name: str):
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    module = importlib.import_module(_LAZY[name], __name__)
    value = module if name == "linear" else getattr(module, name)
    globals()[name] = value  # found directly from now on
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))


try:
    __version__ = importlib.metadata.version("formation-jax")
except importlib.metadata.PackageNotFoundError:  # pragma: no cover - source tree without install
    __version__ = "0.0.0"

__all__ = [
    # workflow
    "load_scenario", "scenario_from_dict", "simulate", "monte_carlo", "tune", "tracking_cost", "read_csv",
    "enable_compilation_cache",
    # files for other tools (CCSDS OEM, one object per file; a Trajectory writes its own: to_oems, to_aem, ...)
    "write_oem", "write_oems",
    # formation design
    "roe", "passive_safety_margin", "state_transition_matrix",
    # data types and errors
    "Scenario", "Orbit", "Leader", "Followers", "Perturbations", "Simulation", "Tuning", "MonteCarlo", "Dispersion",
    "Trajectory", "MonteCarloResult", "ScenarioError", "CheckpointMismatch",
    # controllers and adjoints: what a controller author needs
    "AbstractController", "PDController", "PassivityController", "attitude_error", "LeaderKinematics",
    "leader_kinematics", "DiscreteAdjoint",
    # the formation vector field (also in fj.relative)
    "FormationState", "ModelParams", "model_params", "formation_vector_field", "initial_state",
    # namespaces
    "relative", "orbit", "quaternion", "perturbations", "rigid_body", "model_eci", "plots", "linear", "actuators",
]
"""The public API: workflow verbs and data types at the top, the seeds' symbols in namespaces
(``fj.relative.C_t``, ``fj.rigid_body...``). The seed 002 matrices are still reachable at the top level
(``fj.C_t``, ...) for code written before ``fj.relative``; they are not part of ``__all__``."""
