"""The compiled monitor path: the energy monitor fed from the monitor sensor plugin's rows.

With the compiled backend the model carries ``dualarm.monitor`` (native/src/monitor_plugin.c),
a sensor plugin evaluated in mj_sensorVel of each step's first forward pass. After mj_step
the main data's derived quantities, sensordata included, describe the state the step started
from (MUJOCO_NOTES; RK4's later stages skip sensors), so the row read after step k is state
k's: the monitor runs one state behind the physics, and the last state (never the start of a
step) is evaluated once more on a scratch MjData with mj_fwdPosition, mj_fwdVelocity and
mj_sensorVel, exactly the quantities the Python path computes for every state. Per step the
observer only copies the row into a buffer, handed to `EnergyMonitor.observe_rows`
BUFFER_ROWS at a time (the monitor emits whole blocks anyway).
"""

from __future__ import annotations

import mujoco
import numpy as np

from dualarm_sim.monitor.energy_monitor import EnergyMonitor
from dualarm_sim.native.monitor_mjcf import SensorLayout

BUFFER_ROWS = 500  # rows handed to the monitor at once (any size: observe_rows splits blocks)


class InStepObserver:
    """Feeds ``monitor`` from the monitor sensor of ``model`` (`attach` returns None when the
    model has none). ``observe(data, k)`` is called where the Python path's
    ``monitor.observe(data, k)`` is (state k = after k steps); ``finish(data, steps,
    diverged)`` captures what the lag left out."""

    def __init__(self, monitor: EnergyMonitor, layout: SensorLayout) -> None:
        self.monitor = monitor
        self.layout = layout
        self.model = monitor.model
        self.scratch = mujoco.MjData(self.model)
        self._rows = slice(layout.adr, layout.adr + layout.dim)
        # Rows are buffered and handed over a monitor block at a time (one copy per step).
        self._buffer = np.zeros((BUFFER_ROWS, layout.dim))
        self._n = 0  # rows in the buffer
        self._k0 = monitor.n_observed  # state index of the buffer's first row
        self._data: mujoco.MjData | None = None  # the live data (observe's)

    @staticmethod
    def attach(monitor: EnergyMonitor) -> InStepObserver | None:
        layout = SensorLayout.of(monitor.model)
        return None if layout is None else InStepObserver(monitor, layout)

    @property
    def rows(self) -> slice:
        """The monitor sensor's slice of sensordata."""
        return self._rows

    @property
    def n_observed(self) -> int:
        """States captured so far (handed to the monitor or buffered)."""
        return self._k0 + self._n

    def observe(self, data: mujoco.MjData, k: int) -> None:
        """After step k - 1 (k >= 1): sensordata holds state k - 1; state 0 waits for step 0."""
        self._data = data
        if k >= 1 and self.n_observed == k - 1:
            self.observe_block(data, data.sensordata[None, self._rows], k - 1)

    def observe_block(self, data: mujoco.MjData, rows: np.ndarray, k: int) -> None:
        """Rows (n, layout.dim) of states k .. k + n - 1, as n calls of `observe` after their steps
        would take them (``data``: the live data after the block's last step). The buffer is
        handed over where those calls would hand it over, so a block that ends where the
        buffer fills gives the monitor exactly what the per-step calls give it."""
        if k != self.n_observed:
            raise ValueError(
                f"rows must follow in order: expected state {self.n_observed}, got {k}"
            )
        self._data = data
        done, n = 0, len(rows)
        while done < n:
            take = min(n - done, len(self._buffer) - self._n)
            self._buffer[self._n : self._n + take] = rows[done : done + take]
            self._n += take
            done += take
            if self._n == len(self._buffer):
                self._flush()

    def _flush(self) -> None:
        # rows the monitor already holds (a Ctrl-C may have cut a hand-over short)
        taken = self.monitor.n_observed - self._k0
        if self._n > taken:
            self.monitor.observe_rows(
                self._buffer[taken : self._n], self._k0 + taken, self.layout, self._data
            )
        self._k0 += self._n
        self._n = 0

    def finish(self, data: mujoco.MjData, steps: int, diverged: bool) -> None:
        """End of run after ``steps`` steps: the pre-step state of the last step if the loop
        left it out, then (unless the last step diverged) the final state."""
        self._flush()
        if steps >= 1 and self.monitor.n_observed == steps - 1:
            self.monitor.observe_rows(
                data.sensordata[None, self._rows], steps - 1, self.layout, data
            )
        if not diverged and self.monitor.n_observed == steps:
            self.monitor.observe_rows(final_row(self.model, self.scratch, data, self.layout)[None],
                                      steps, self.layout, data)  # fmt: skip

    @property
    def room(self) -> int:
        """Rows the buffer takes before it is handed to the monitor."""
        return len(self._buffer) - self._n

    def kinematics(self, qpos: np.ndarray) -> mujoco.MjData:
        """The scratch data with the position kinematics of ``qpos`` (nq,) (for the
        recorder's body poses at the state just stepped to)."""
        self.scratch.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.scratch)
        return self.scratch


def final_row(
    model: mujoco.MjModel, scratch: mujoco.MjData, data: mujoco.MjData, layout: SensorLayout
) -> np.ndarray:
    """The monitor row of ``data``'s current state (one not yet started as a step), (dim,).

    The actuator force is ``data``'s: the torque of the step that led here, as the sensor
    reads it at the start of the next step; so are the time and the plugin state (the law's
    setpoint, which the sensor books the law against).
    """
    scratch.time = data.time
    scratch.qpos[:] = data.qpos
    scratch.qvel[:] = data.qvel
    scratch.plugin_state[:] = data.plugin_state
    scratch.actuator_force[:] = data.actuator_force
    mujoco.mj_fwdPosition(model, scratch)
    mujoco.mj_fwdVelocity(model, scratch)
    mujoco.mj_sensorVel(model, scratch)
    return scratch.sensordata[layout.adr : layout.adr + layout.dim].copy()
