"""Flight software in the loop (``shared/spec/conventions.md``, "Flight software"): sampled control with a
zero-order hold, thrusters and their modulators, reaction wheels, impulsive manoeuvres and propellant.

A layer above the plant, not flags inside its vector field: :mod:`.config` holds what the scenario file says
(:class:`FlightSoftware`), :mod:`.allocation` turns a commanded force and torque into thruster forces and wheel
torques, :mod:`.loop` runs the loop inside the one diffrax solve of an engine (the ticks, the held commands, the
pulse edges and the manoeuvres as step ends, never crossed by a step)."""

from .config import G0, FlightSoftware, Hardware

__all__ = ["G0", "FlightSoftware", "Hardware"]
