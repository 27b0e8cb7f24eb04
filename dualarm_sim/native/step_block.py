"""`BlockStepper`: the runner's step loop for a block of steps in C (native/src/step_block.c).

With the compiled backend the law and the monitor's per-step quantities are computed inside
mj_step, so a block of steps needs no Python: ``dualarm_step_block`` calls mj_step up to n
times, copies each step's monitor-sensor row (and, sampled, the held sample in the law
plugin's state, and the new qpos) into preallocated buffers, and stops after the first step
whose state diverged, as `runner.divergence` judges it. ctypes releases the GIL for the call,
so the sinks' writer threads run on another core while the physics steps. The runner's
per-step loop (runner.run ``step_blocks=False``) is the reference: both give the same run,
bit for bit (tests/test_block_step.py).
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

import mujoco
import numpy as np

from dualarm_sim.native.loader import library_path, plugin_status

_SYMBOL = "dualarm_step_block"
# The C function's stop codes (step_block.c), for a state runner.divergence cannot word
WHY = {1: "MuJoCo warning", 2: "non-finite state", 3: "runaway joint speed"}

_function: ctypes._CFuncPtr | None = None  # type: ignore[name-defined]
_looked_up = False


def _lookup() -> ctypes._CFuncPtr | None:  # type: ignore[name-defined]
    """The C function, once per process; None if the library is not loaded or predates it."""
    global _function, _looked_up
    if not _looked_up:
        _looked_up = True
        if plugin_status().loaded:
            try:
                fn = getattr(ctypes.CDLL(str(library_path())), _SYMBOL)
            except (OSError, AttributeError):
                fn = None
            if fn is not None:
                p, i = ctypes.c_void_p, ctypes.c_int
                fn.argtypes = [p, p, i, ctypes.c_double, p, i, i, p, i, i, p, ctypes.POINTER(i)]
                fn.restype = i
            _function = fn
    return _function


def available() -> bool:
    """Whether the block step is in the loaded library."""
    return _lookup() is not None


@dataclass
class BlockResult:
    """What one block did: ``steps`` taken (the last one diverged if ``why``), its
    buffers' first ``steps`` rows (views, overwritten by the next block)."""

    steps: int
    why: int  # 0: no divergence; else step_block.c's code (WHY)
    rows: np.ndarray  # (steps, row_dim) monitor-sensor rows: row i = state k + i
    held: np.ndarray | None  # (steps, held_dim) plugin state after step k + i, or None
    qpos: np.ndarray  # (steps, nq) qpos after step k + i (state k + i + 1)


class BlockStepper:
    """Steps ``model``/``data`` a block at a time, at most ``capacity`` steps per call.

    ``rows``: the monitor sensor's sensordata slice; ``held``: a slice of plugin_state copied
    after every step (the sampled law's held sample), or None.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        rows: slice,
        held: slice | None,
        capacity: int,
        qvel_runaway: float,
    ) -> None:
        fn = _lookup()
        if fn is None:
            raise RuntimeError(f"{library_path()} has no {_SYMBOL} (rebuild: pip install -e .)")
        self._fn = fn
        self.capacity = capacity
        self.qvel_runaway = float(qvel_runaway)
        self._row = (rows.start, rows.stop - rows.start)
        self._held = None if held is None else (held.start, held.stop - held.start)
        self._rows = np.zeros((capacity, self._row[1]))
        self._held_buf = None if self._held is None else np.zeros((capacity, self._held[1]))
        self._qpos = np.zeros((capacity, model.nq))
        self._why = ctypes.c_int(0)

    def step(self, model: mujoco.MjModel, data: mujoco.MjData, n: int) -> BlockResult:
        """Up to ``n`` (<= capacity) steps of mj_step; stops after a diverged state."""
        if not 0 < n <= self.capacity:
            raise ValueError(f"block of {n} steps: 1 .. {self.capacity} allowed")
        held_ptr, held_adr, held_dim = None, 0, 0
        if self._held_buf is not None and self._held is not None:
            held_ptr = self._held_buf.ctypes.data
            held_adr, held_dim = self._held
        taken = self._fn(
            model._address, data._address, n, self.qvel_runaway,
            self._rows.ctypes.data, self._row[0], self._row[1],
            held_ptr, held_adr, held_dim,
            self._qpos.ctypes.data, ctypes.byref(self._why),
        )  # fmt: skip
        held = None if self._held_buf is None else self._held_buf[:taken]
        return BlockResult(taken, self._why.value, self._rows[:taken], held, self._qpos[:taken])
