"""A diffrax solver around another: :class:`DelegatingSolver`, what the package's solver wrappers share."""

from __future__ import annotations

import diffrax


class DelegatingSolver(diffrax.AbstractWrappedSolver):
    """``solver``'s own terms, interpolation, orders and vector field, for a wrapper that adds to its ``init`` and
    ``step`` (the closest approach's :class:`formation_jax._solve.closest_approach.ClosestApproachSolver`, the flight
    software's :class:`formation_jax._flight.loop.FlightSolver`)."""

    solver: diffrax.AbstractSolver

    @property
    def term_structure(self):
        return self.solver.term_structure

    @property
    def scan_kind(self):  # read by diffrax's adjoints
        return getattr(self.solver, "scan_kind", None)

    @property
    def interpolation_cls(self):  # the wrapped solver's own dense output
        return self.solver.interpolation_cls

    @property
    def term_compatible_contr_kwargs(self):
        return self.solver.term_compatible_contr_kwargs

    def order(self, terms):
        return self.solver.order(terms)

    def strong_order(self, terms):
        return self.solver.strong_order(terms)

    def error_order(self, terms):
        return self.solver.error_order(terms)

    def func(self, terms, t0, y0, args):
        return self.solver.func(terms, t0, y0, args)
