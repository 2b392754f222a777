"""Figures: a trajectory (the seed's Fig. 3 and Fig. 4), its relative orbital elements and a Monte Carlo run."""

from .montecarlo import plot_dispersion_envelopes as plot_dispersion_envelopes
from .montecarlo import plot_final_scatter as plot_final_scatter
from .montecarlo import save_montecarlo_figures as save_montecarlo_figures
from .roe import plot_roe as plot_roe
from .roe import save_roe_figure as save_roe_figure
from .trajectory import plot_relative_rotation as plot_relative_rotation
from .trajectory import plot_relative_translation as plot_relative_translation
from .trajectory import save_trajectory_figures as save_trajectory_figures
