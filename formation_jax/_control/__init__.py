"""Controllers for the follower inputs U: registered by the scenario key ``control.kind``."""

from .base import AbstractController as AbstractController
from .base import attitude_error as attitude_error
from .base import smooth_limit as smooth_limit
from .passivity import PassivityController as PassivityController
from .pd import PDController as PDController

CONTROLLERS = {"pd": PDController, "passivity": PassivityController}
"""Controller classes by the scenario's ``control.kind`` ("none" means no controller)."""
