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

The digital controller's memory at a sample boundary (before step k, k a positive multiple
of P), as a flat vector (`SampledStepper.memory`, the compiled `CompiledStepper.memory`, the
same layout): ``[s, u_{j-L}, ..., u_{j-1}]``, the sensor chain's state s
(`SensorPipeline.state`; none without a chain), then the ``L = ceil(D/P)`` ctrl vectors (nu,)
[N m] still on their way, oldest first (if D mod P = r != 0, u_{j-L} is the one held for
the first r steps of the period, the others are queued). The noise counter is left out:
the linearised map (linearize/) is of the mean loop, built with the noise off.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager

import mujoco
import numpy as np

from dualarm_sim.controllers.base import Controller
from dualarm_sim.controllers.sensing import SensorParams, SensorPipeline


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


def queue_length(period_steps: int, delay_steps: int) -> int:
    """L = ceil(D/P): ctrl vectors of a digital controller's memory (module docstring)."""
    return math.ceil(delay_steps / period_steps)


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

    def restart(self, data: mujoco.MjData) -> None:
        """Forget the memory: the next step is step 0 (which also forgets it by itself)."""
        self._queue.clear()
        if self.sensor is not None:
            self.sensor.reset()

    @property
    def sensor_params(self) -> SensorParams | None:
        """The sensor chain's parameters, None = no chain (the law sees the true wrench)."""
        return None if self.sensor is None else self.sensor.params

    def memory(self, data: mujoco.MjData) -> np.ndarray:
        """The controller's memory (module docstring), read at a sample boundary after the
        first period: (L nu + sensor state,). ``data.ctrl`` holds the held output."""
        n_queued = self.delay_steps // self.period_steps
        if len(self._queue) != n_queued:
            raise ValueError("the memory is read at a sample boundary after the first period")
        held = [data.ctrl.copy()] if self.delay_steps % self.period_steps else []
        queued = [self._as_ctrl(data, tau) for _, tau in self._queue]
        chain = [self.sensor.state()] if self.sensor is not None else []
        return np.concatenate([*chain, *held, *queued, np.zeros(0)])

    def set_memory(self, data: mujoco.MjData, k: int, memory: np.ndarray) -> None:
        """Make ``memory`` (layout of `memory`) the controller's before step ``k`` (a positive
        multiple of period_steps); the held output goes to ``data.ctrl``."""
        P, D, nu = self.period_steps, self.delay_steps, data.ctrl.size
        if k <= 0 or k % P:
            raise ValueError(f"k must be a positive multiple of {P}, got {k}")
        L, ns = queue_length(P, D), self.sensor.params.state_dim if self.sensor else 0
        u = [memory[ns + a * nu : ns + (a + 1) * nu] for a in range(L)]
        if D % P:
            data.ctrl[:] = u[0]
            u = u[1:]
        n = len(u)  # = D // P, the samples k - (n - a) P still queued
        dof, act = self.controller._dof_adr, self.controller._ctrl_adr
        self._queue.clear()
        for a, ua in enumerate(u):
            tau = np.zeros(data.qvel.size)
            tau[dof] = ua[act]
            self._queue.append((k - (n - a) * P + D, tau))
        if self.sensor is not None:
            self.sensor.set_state(memory[:ns])

    def _as_ctrl(self, data: mujoco.MjData, tau: np.ndarray) -> np.ndarray:
        """The ctrl vector (nu,) that writing ``tau`` would leave in ``data.ctrl``."""
        u = data.ctrl.copy()
        u[self.controller._ctrl_adr] = tau[self.controller._dof_adr]
        return u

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
