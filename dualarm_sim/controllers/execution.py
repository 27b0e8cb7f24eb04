"""Execution modes: how a controller's output reaches the physics step.

``continuous``: the controller is MuJoCo's control callback, so it is evaluated from the
state being integrated at every call of mj_forward inside mj_step — with RK4, at every stage.
This is the paper's continuous-time closed loop (THEORY section 3).

``sampled``: a digital controller. The law is evaluated every ``period_steps`` physics steps
from the current state and held (zero-order hold), and its output reaches the actuators
``delay_steps`` later. Euler/implicitfast use MuJoCo's split step (mj_step1, set ctrl,
mj_step2: bit-identical to mj_step); RK4 computes kinematics with mj_fwdPosition/mj_fwdVelocity
first, because the split step silently falls back to Euler under RK4 (MUJOCO_NOTES). A
sampled controller may also see its force sensor through noise, a filter and a delay
(controllers/sensing.py), applied to each sample before the law.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager

import mujoco
import numpy as np

from dualarm_sim.controllers.base import Controller
from dualarm_sim.controllers.sensing import SensorPipeline


@contextmanager
def control_callback(controller: Controller | None) -> Iterator[None]:
    """Install ``controller`` as MuJoCo's (process-global) control callback; restore on exit.

    ``None`` runs the block with no callback (sampled mode: nothing else may write ctrl).
    """
    previous = mujoco.get_mjcb_control()
    mujoco.set_mjcb_control(controller)
    try:
        yield
    finally:
        mujoco.set_mjcb_control(previous)


class ContinuousStepper:
    """Steps with the controller inside mj_step (install it with `control_callback`)."""

    mode = "continuous"

    def __init__(self, controller: Controller) -> None:
        self.controller = controller

    def step(self, model: mujoco.MjModel, data: mujoco.MjData, k: int) -> None:
        """Advance physics step k (0-based)."""
        mujoco.mj_step(model, data)


class SampledStepper:
    """Zero-order hold at a controller rate, with an output delay of whole physics steps.

    The output queue is primed with the first sample, as if the system had rested in its
    initial state before t = 0. ``sensor`` (a `SensorPipeline`, controllers/sensing.py, or
    None) is the sensor chain between the measured and the law's wrench, run once per sample.
    The controller's memory, i.e. the output queue and the sensor's filter, FIFO and noise
    generator, is owned here and reset at step 0, so every run from step 0 is deterministic.
    """

    mode = "sampled"

    def __init__(
        self,
        controller: Controller,
        *,
        period_steps: int,
        delay_steps: int,
        sensor: SensorPipeline | None = None,
    ) -> None:
        if period_steps < 1 or delay_steps < 0:
            raise ValueError("period_steps must be >= 1 and delay_steps >= 0")
        self.controller = controller
        self.period_steps = period_steps
        self.delay_steps = delay_steps
        self.sensor = sensor
        self.seen = np.full(6, np.nan)
        """The wrench (6,) [N, N m] the law saw at the latest sample (after the sensor chain),
        NaN before the first; for recording only."""
        self._queue: deque[tuple[int, np.ndarray]] = deque()
        self._split = None

    def _sample(self, model: mujoco.MjModel, data: mujoco.MjData, k: int) -> None:
        if k % self.period_steps == 0:
            if k == 0:
                self._queue.clear()
                if self.sensor is not None:
                    self.sensor.reset()
            out = self.controller.evaluate(model, data, sensor=self.sensor)
            tau, self.seen = out.tau, out.state.F_s.copy()
            if k == 0:
                self.controller.write(data, tau)  # primed history for t < delay
            self._queue.append((k + self.delay_steps, tau))
        while self._queue and self._queue[0][0] <= k:
            self.controller.write(data, self._queue.popleft()[1])

    def step(self, model: mujoco.MjModel, data: mujoco.MjData, k: int) -> None:
        """Advance physics step k (0-based): sample if due, apply due outputs, integrate."""
        if self._split is None:
            self._split = model.opt.integrator != mujoco.mjtIntegrator.mjINT_RK4
        if self._split:
            mujoco.mj_step1(model, data)
            self._sample(model, data, k)
            mujoco.mj_step2(model, data)
        else:
            mujoco.mj_fwdPosition(model, data)
            mujoco.mj_fwdVelocity(model, data)
            self._sample(model, data, k)
            mujoco.mj_step(model, data)
