"""Figures of a trajectory: the seed's Fig. 3 (relative translation) and Fig. 4 (relative rotation)."""

from .trajectory import plot_relative_rotation as plot_relative_rotation
from .trajectory import plot_relative_translation as plot_relative_translation
from .trajectory import save_trajectory_figures as save_trajectory_figures
