"""A progress bar in the user's units: :class:`SimulatedTimeProgressMeter`.

diffrax's ``TqdmProgressMeter`` counts percent of the integration interval and shows "%/s". A formation engineer
reads simulated seconds and orbits: this meter is the same bar (the same host callback every ``refresh_steps``
steps) labelled with the simulated time reached, the horizon and, given the leader's period, the orbits flown.
"""

from __future__ import annotations

import diffrax
import equinox as eqx


class SimulatedTimeProgressMeter(diffrax.TqdmProgressMeter):
    """``diffrax.TqdmProgressMeter`` showing simulated time: "3000/7500 s simulated, 0.55 of 1.37 orbits".

    Args:
        duration_s: the horizon [s] (a Python number: the bar is drawn on the host).
        period_s: the leader's orbital period [s], to show orbits too; None: time only.
        refresh_steps: solver steps between updates of the bar (each update is a host callback).
    """

    duration_s: float = eqx.field(static=True, default=1.0)
    period_s: float | None = eqx.field(static=True, default=None)

    def _init_bar(self):
        import tqdm

        return tqdm.tqdm(total=float(self.duration_s), unit="s", desc="simulating",
                         bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} s simulated"
                                    "{postfix} [{elapsed}<{remaining}]")

    def _label(self, bar) -> None:
        if self.period_s:
            bar.set_postfix_str(f"{bar.n / self.period_s:.2f} of {self.duration_s / self.period_s:.2f} orbits",
                                refresh=False)

    def _step_bar(self, bar, progress) -> None:
        bar.n = float(progress) * float(self.duration_s)
        self._label(bar)
        bar.refresh()

    def _close_bar(self, bar) -> None:
        bar.n = float(self.duration_s)
        self._label(bar)
        bar.refresh()
        bar.close()
