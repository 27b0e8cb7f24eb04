"""Per-block cost of the energy monitor's block arithmetic (`EnergyMonitor._process`) and of
the compiled feed's hand-over (`observe_rows`), C audit against the numpy reference.

    python benchmarks/bench_monitor_block.py [--duration 2] [--repeats 5]

For each scenario, `runner.run` on the compiled backend twice per round: with the C monitor
(the monitor sensor computes the per-state quantities inside the step, `_process` copies
them: monitor_plugin.c) and with the Python reference monitor (its `_process` computes them
in numpy from the scratch MjData's quantities). Printed: the median over rounds of the mean
`_process` time per block (us) and per state (us/state), the ratio reference / C, and for the
C monitor the whole `observe_rows` hand-over per state (the block copies, the joint-limit
check and `_process`).

Then the whole runner loop (`runner.run`'s wall time, no sinks, us per physics step) of the
compiled backend with the C monitor, against the same run whose blocks ignore the C audit
and compute everything with the numpy reference from the sensor rows' MuJoCo quantities (the
compiled monitor path as it was before the audit moved into C), paired in rounds, for RK4 and
implicitfast. The machines are shared and noisy: read the ratios.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from dualarm_sim.monitor.energy_monitor import EnergyMonitor
from dualarm_sim.runner import run
from dualarm_sim.scenario import load_scenario

SCENARIOS = ("pp_hold", "pf_hold", "sampled_delay", "pf_transport")


def _timed(fn: Callable[..., Any], log: list[tuple[float, int]], states: Callable[[Any], int]):
    """``fn`` (a method) that appends (seconds, states handled) per call to ``log``."""

    def wrapper(self: Any, *a: Any, **k: Any) -> Any:
        n0 = states(self)
        t0 = time.perf_counter()
        try:
            return fn(self, *a, **k)
        finally:
            log.append((time.perf_counter() - t0, states(self) - n0))

    return wrapper


def measure(name: str, duration: float, c_monitor: bool) -> tuple[float, float, float]:
    """(us per block, us per state) of `_process` and us per state of `observe_rows` for one
    run; blocks that handled no state are not counted."""
    process: list[tuple[float, int]] = []
    rows: list[tuple[float, int]] = []
    saved = EnergyMonitor._process, EnergyMonitor.observe_rows
    EnergyMonitor._process = _timed(saved[0], process, lambda m: m._processed)  # type: ignore[method-assign]
    EnergyMonitor.observe_rows = _timed(saved[1], rows, lambda m: m.n_observed)  # type: ignore[method-assign]
    try:
        s = load_scenario(name, [f"run.duration={duration}", "controller.backend=compiled"])
        run(s, write_files=False, compiled_monitor=c_monitor)
    finally:
        EnergyMonitor._process, EnergyMonitor.observe_rows = saved  # type: ignore[method-assign]
    blocks = [(t, n) for t, n in process if n]
    per_block = sum(t for t, _ in blocks) / len(blocks) * 1e6
    per_state = sum(t for t, _ in blocks) / sum(n for _, n in blocks) * 1e6
    fed = sum(n for _, n in rows)
    feed = sum(t for t, _ in rows) / fed * 1e6 if fed else float("nan")
    return per_block, per_state, feed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=2.0)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(
        "EnergyMonitor._process per block (mean; blocks of up to 500 states) and per state, "
        f"{args.duration:g}-s runs, compiled backend, median of {args.repeats} rounds"
    )
    head = ("", "C us/blk", "C us/st", "py us/blk", "py us/st", "py/C", "C feed us/st")
    print(f"{head[0]:16s}" + "".join(f"{h:>13s}" for h in head[1:]))
    for name in SCENARIOS:
        c: list[tuple[float, float, float]] = []
        py: list[tuple[float, float, float]] = []
        for _ in range(args.repeats):  # interleaved, so a load change hits both alike
            c.append(measure(name, args.duration, True))
            py.append(measure(name, args.duration, False))
        ratio = statistics.median(p[1] / q[1] for p, q in zip(py, c, strict=True))
        cols = (
            statistics.median(x[0] for x in c),
            statistics.median(x[1] for x in c),
            statistics.median(x[0] for x in py),
            statistics.median(x[1] for x in py),
            ratio,
            statistics.median(x[2] for x in c),
        )
        print(f"{name:16s}" + "".join(f"{v:13.2f}" for v in cols))
    runner_loop(args.duration, args.repeats)


def _numpy_blocks() -> Callable[[], None]:
    """Make C-fed blocks use the numpy reference (returns the undo)."""
    saved = EnergyMonitor._from_audit, EnergyMonitor._audit_mismatch

    def reference(self: EnergyMonitor, lo: int, nb: int) -> None:
        self._reference(slice(lo, lo + nb), slice(0, nb))

    EnergyMonitor._from_audit = reference  # type: ignore[method-assign]
    EnergyMonitor._audit_mismatch = lambda self, lo, nb: np.zeros(0, dtype=int)  # type: ignore[method-assign]

    def undo() -> None:
        EnergyMonitor._from_audit, EnergyMonitor._audit_mismatch = saved  # type: ignore[method-assign]

    return undo


def runner_loop(duration: float, repeats: int) -> None:
    print(f"\nrunner.run loop, no sinks, pp_hold {duration:g} s, compiled backend + C monitor rows")
    print(f"{'':16s}{'C audit us/step':>17s}{'numpy us/step':>15s}{'numpy/C':>9s}")
    for integrator in ("RK4", "implicitfast"):
        s = load_scenario(
            "pp_hold",
            [f"run.duration={duration}", "controller.backend=compiled",
             f"model.integrator={integrator}"],
        )  # fmt: skip
        n = round(duration / s.model.timestep)
        c, py = [], []
        for _ in range(repeats):
            c.append(run(s, write_files=False).summary["wall_time_s"] / n * 1e6)
            undo = _numpy_blocks()
            try:
                py.append(run(s, write_files=False).summary["wall_time_s"] / n * 1e6)
            finally:
                undo()
        ratio = statistics.median(p / q for p, q in zip(py, c, strict=True))
        print(
            f"{integrator:16s}{statistics.median(c):15.2f}{statistics.median(py):13.2f}{ratio:9.2f}"
        )


if __name__ == "__main__":
    main()
