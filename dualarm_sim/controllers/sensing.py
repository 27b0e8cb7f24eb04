"""The force/torque sensor as a digital controller sees it: noise, low-pass filter, delay.

MuJoCo's sensor ``noise`` attribute is metadata only (MUJOCO_NOTES), so the sensor chain is
modelled here, on the sensed wrench ``F_s`` (6,) [N, N m] (world frame, force first) that
`measure` computes from the state. It runs once per control sample n (period T =
1/controller.rate_hz), between `measure` and the law, and only in sampled mode:

    x[n] = F_s(t_n) + w[n]                  w: zero-mean Gaussian, std (noise_N x3, noise_Nm x3)
    y[n] = y[n-1] + alpha (x[n] - y[n-1])   alpha = 1 - exp(-2 pi filter_hz T); filter off: y = x
    z[n] = y[n - d]                         d = delay_samples, a FIFO of d samples

and the law sees ``z[n]``. Per wrench component this is the LTI system
``Z(z) = alpha z^-d / (1 - (1 - alpha) z^-1) X(z)`` (`SensorParams.state_space`). Its step
response is the continuous first-order filter's ``1 - exp(-2 pi fc t)`` at t = (n + 1) T for a
step that is in sample 0 (the exact ZOH discretisation with the sample held over the period
that ends at t_n, as an averaging sensor delivers it): the filter adds no transport delay of
its own, delay is only ever ``d``. (MATLAB's ``c2d(.., 'zoh')`` form, 1 - alpha at n = 1 and 0
at n = 0, is this filter plus one sample of delay.)

Choices, and why:

* Clocked at the control rate: the filter is discretised at T and the delay is a whole number
  of control periods (a FIFO of samples), so the scenario requires controller.sensor_delay_ms
  to be a multiple of 1000/rate_hz ms.
* World frame: isotropic noise has the same distribution in every frame, and filtering or
  delaying in the sensor frame instead differs only by the follower's rotation within the
  filter's time constant; the world frame keeps the chain LTI for linearisation.
* Memory (filter state, FIFO, sample counter) is explicit here, owned by the sampled stepper,
  never hidden in the law, which stays a pure function of the measured state. `reset` makes a
  run deterministic: the noise of sample n is a function of (run.seed, `NOISE_STREAM`, n)
  alone (the counter-based generator of controllers/noise.py, the same numbers as the
  compiled backend's), and the first sample after a reset primes the filter and the FIFO with
  the noise-free wrench, as if the system had rested in its initial state before t = 0 (like
  the output queue).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from dualarm_sim.controllers.noise import gaussian6, stream_base

#: spawn key of the sensor-noise stream under run.seed (other consumers of the seed use others)
NOISE_STREAM = 1


@dataclass(frozen=True)
class SensorParams:
    """Parameters of the sensor chain. period_s [s] > 0: control period T. noise_N [N] and
    noise_Nm [N m] >= 0: noise std per force / torque component. filter_hz [Hz] in
    [0, 1/(2T)): first-order cut-off (0 = off). delay_samples >= 0: delay in control periods.
    seed: run.seed."""

    period_s: float
    noise_N: float = 0.0
    noise_Nm: float = 0.0
    filter_hz: float = 0.0
    delay_samples: int = 0
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.period_s > 0:
            raise ValueError(f"period_s must be > 0, got {self.period_s}")
        if not (self.noise_N >= 0 and self.noise_Nm >= 0):
            raise ValueError(f"noise std must be >= 0, got {self.noise_N}, {self.noise_Nm}")
        if not 0 <= self.filter_hz < 0.5 / self.period_s:
            nyquist = 0.5 / self.period_s
            raise ValueError(f"filter_hz must be in [0, {nyquist:g}), got {self.filter_hz}")
        if self.delay_samples < 0:
            raise ValueError(f"delay_samples must be >= 0, got {self.delay_samples}")

    @property
    def alpha(self) -> float:
        """Filter gain [-] per sample: 1 - exp(-2 pi fc T); 1 when the filter is off."""
        if self.filter_hz == 0:
            return 1.0
        return -math.expm1(-2.0 * math.pi * self.filter_hz * self.period_s)

    @property
    def delay_s(self) -> float:
        """Sensor delay [s] = delay_samples * T."""
        return self.delay_samples * self.period_s

    @property
    def std(self) -> np.ndarray:
        """Noise std per wrench component, (6,) [N x3, N m x3]."""
        return np.repeat([self.noise_N, self.noise_Nm], 3)

    @property
    def active(self) -> bool:
        """False when the chain is the identity (no noise, no filter, no delay)."""
        return bool(self.noise_N or self.noise_Nm or self.filter_hz or self.delay_samples)

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C, D) of one wrench component, x[n] -> z[n], in control samples.

        State s[n] = (y[n-1], ..., y[n-m]) with m = max(d, 1): s[n+1] = A s[n] + B x[n],
        z[n] = C s[n] + D x[n]. The six components are independent copies (np.kron(I6, .)).
        A pipeline after its priming sample of value F0 is in state s = F0 * ones(m).
        """
        a, d = self.alpha, self.delay_samples
        m = max(d, 1)
        A = np.zeros((m, m))
        A[0, 0] = 1.0 - a
        A[1:, :-1] = np.eye(m - 1)
        B = np.zeros((m, 1))
        B[0, 0] = a
        C = np.zeros((1, m))
        D = np.zeros((1, 1))
        if d == 0:
            C[0, 0], D[0, 0] = 1.0 - a, a
        else:
            C[0, d - 1] = 1.0
        return A, B, C, D

    @property
    def state_dim(self) -> int:
        """Dimension of the chain's (noise-free) state over all six components: 6 max(d, 1)
        (`state_space`), 0 for an inactive chain (which runs as no chain at all)."""
        return 6 * max(self.delay_samples, 1) if self.active else 0


class SensorPipeline:
    """The stateful sensor chain of one run; call it with each control sample's true wrench.

    `last_true` and `last_sensed` (6,) hold the most recent sample's input and output (for
    logging and tests); `n_samples` counts samples since the last `reset`.
    """

    def __init__(self, params: SensorParams) -> None:
        self.params = params
        self._std = params.std
        self._noisy = bool(np.any(self._std))
        self._alpha = params.alpha
        self.reset()

    def reset(self) -> None:
        """Forget everything: the sample counter restarts at 0; the next sample primes."""
        self._base = stream_base(self.params.seed, NOISE_STREAM)
        self._y: np.ndarray | None = None
        self._fifo: deque[np.ndarray] = deque()
        self.n_samples = 0
        self.last_true = np.zeros(6)
        self.last_sensed = np.zeros(6)

    def __call__(self, F_s: np.ndarray) -> np.ndarray:
        """One control sample: the true wrench F_s (6,) -> the wrench the law sees (6,)."""
        F_s = np.array(F_s, dtype=float)
        if self._y is None:  # priming: at rest before t = 0
            self._y = F_s.copy()
            self._fifo.extend(F_s.copy() for _ in range(self.params.delay_samples))
        x = F_s + self._std * gaussian6(self._base, self.n_samples) if self._noisy else F_s
        if self._alpha == 1.0:
            self._y = x.copy()
        else:
            self._y = self._y + self._alpha * (x - self._y)
        if self._fifo:
            self._fifo.append(self._y)
            out = self._fifo.popleft().copy()
        else:
            out = self._y.copy()
        self.n_samples += 1
        self.last_true, self.last_sensed = F_s, out
        return out

    def state(self) -> np.ndarray:
        """The chain's state s (`SensorParams.state_dim`,) [N, N m], component-major: per
        component (y[n-1], ..., y[n-m]) as in `SensorParams.state_space` (the noise counter
        is not in it). Raises ValueError before the priming sample."""
        if self._y is None:
            raise ValueError("the sensor chain has no state before its first sample")
        if not self._fifo:
            return self._y.copy()
        return np.stack(list(self._fifo)[::-1], axis=1).reshape(-1)  # newest first

    def set_state(self, s: np.ndarray) -> None:
        """Make ``s`` (layout of `state`) the chain's state, as if primed already."""
        d = self.params.delay_samples
        lags = np.asarray(s, dtype=float).reshape(6, max(d, 1))
        self._y = lags[:, 0].copy()  # y[n-1], the filter's memory
        self._fifo = deque(lags[:, i].copy() for i in reversed(range(d)))  # oldest first
