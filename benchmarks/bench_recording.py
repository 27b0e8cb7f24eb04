"""CPU cost of the sinks per physics step, per sink and per stage, on a run's real blocks.

The rows are a real run's: a 2-s pp_hold run is recorded in memory (its header: the
runner's /monitor and /control layouts, the model, the 16 bodies at the scenario's pose
rate), then its rows are tiled to ``--steps`` steps and fed to a `Recorder` as the runner
feeds it: 500-row `append_block` calls, the pose samples of each block's span first. Each
configuration runs ``--repeats`` times, interleaved (one round runs every configuration once),
and the tables show medians, all per physics step:

- pass 1, fed as fast as possible (feed + `close`):
  ``caller``: the feeding thread's wall time (what `append_block` + `close` keep it busy);
  ``CPU``: the process CPU time (every thread: the caller, the sinks' Python threads,
  Rerun's and foxglove's own native threads); ``+CPU``: over "Recorder only";
  per sink, its Python thread's CPU by stage (`McapSink.stage_cpu_s`: encode = protobuf and
  the chunk's records in numpy, GIL held; write = lz4, CRC-32 and the file write, which
  release the GIL on these buffer sizes; flush. `RerunSink.stage_cpu_s`: columns = the Arrow
  arrays; send_columns = the SDK's work on the worker; markers; poses: all with the GIL held,
  ``send_columns`` included (rerun-sdk 0.41 keeps the GIL for the whole call: a Python
  thread made no progress during a 70-ms call) and "SDK threads": the process CPU the sink
  adds that no Python thread of ours spent (Rerun's chunk encoder and file writer, GIL-free).
- pass 2, the stepping thread emulated (``--step-us`` of GIL-free sleep per step, as the
  compiled runner steps a block in C with the GIL released, then `append_block`):
  ``GIL wait``: how much later than the sleep the stepping thread runs Python again, over
  "Recorder only" (the OS timer slack): the time it waits for the GIL the sinks' Python
  threads hold, or for a core. A sink thread holds the GIL at most for its own CPU time.

- ``--whole-run SECONDS``: then whole `runner.run` calls of pp_hold (compiled backend, the
  scenario's integrator) for that simulated duration, with no sinks, MCAP, MCAP + Rerun
  (save), setup and `close` included (a Rerun chunk still pending at the end is sent by
  `close`, which the runner's ``wall_time_s`` leaves out): wall time and process CPU time per
  step, interleaved rounds, medians.

    python benchmarks/bench_recording.py [--steps 10000] [--repeats 5] [--step-us 25]
        [--whole-run 10]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from dualarm_sim.recording import McapSink, Recorder, RerunSink, RunHeader, Sink
from dualarm_sim.recording.header import Block
from dualarm_sim.runner import run
from dualarm_sim.scenario import load_scenario
from dualarm_sim.sinks import make_recorder, run_header

FEED_ROWS = 500  # rows per append_block, as the runner hands them over
DT_NS = 1_000_000  # 1 ms


class _Capture:
    """A sink that keeps the blocks (the source of the benchmark's rows)."""

    def __init__(self) -> None:
        self.blocks: list[Block] = []

    def open(self, header: RunHeader) -> None:
        self.header = header

    def write_block(self, block: Block) -> None:
        self.blocks.append(block)

    def close(self, status: str) -> None:
        pass


def recorded_run() -> tuple[RunHeader, dict[str, np.ndarray], np.ndarray, float]:
    """A 2-s pp_hold run's header, rows per topic (n, width), poses (k, n_bodies, 7) and pose
    rate [Hz]."""
    capture = _Capture()
    scenario = load_scenario("pp_hold", ["run.duration=2"])
    rate = scenario.record.tf_rate_hz

    def sinks(setup: Any, run_dir: Path) -> Recorder:
        return Recorder(run_header(setup), [capture], tf_rate_hz=rate, timestep=1e-3)

    with tempfile.TemporaryDirectory() as tmp:
        run(scenario, out_dir=Path(tmp), sinks=sinks)
    blocks = capture.blocks
    rows = {t: np.concatenate([b.topics[t] for b in blocks]) for t in capture.header.topics}
    poses = np.concatenate([b.tf_pose for b in blocks])
    return capture.header, rows, poses, rate


def feed(
    rec: Recorder,
    rows: dict[str, np.ndarray],
    poses: np.ndarray,
    steps: int,
    period_ns: int,
    on_block: Callable[[], None] | None = None,
) -> None:
    """`steps` steps of the tiled rows in `FEED_ROWS`-row blocks, poses of each span first."""
    n_rows, n_poses = len(next(iter(rows.values()))), len(poses)
    k = 0
    for a in range(0, steps, FEED_ROWS):
        b = min(a + FEED_ROWS, steps)
        if on_block is not None:
            on_block()
        t = np.arange(a, b, dtype=np.int64) * DT_NS
        for t_pose in range(-(-a * DT_NS // period_ns) * period_ns, b * DT_NS, period_ns):
            if rec.pose_due(t_pose):
                rec.append_pose(t_pose, poses[k % n_poses])
                k += 1
        idx = np.arange(a, b) % n_rows
        rec.append_block(t, {topic: r[idx] for topic, r in rows.items()})


@contextmanager
def thread_cpu_recorded() -> Iterator[None]:
    """Record each sink thread's total CPU time when it ends (`thread_cpu_s` on the sink)."""
    saved = {cls: cls._run for cls in (McapSink, RerunSink)}

    def timed(run_fn: Callable[[Any], None]) -> Callable[[Any], None]:
        def wrapper(self: Any) -> None:
            try:
                run_fn(self)
            finally:
                self.thread_cpu_s = time.thread_time()

        return wrapper

    for cls, fn in saved.items():
        cls._run = timed(fn)  # type: ignore[method-assign]
    try:
        yield
    finally:
        for cls, fn in saved.items():
            cls._run = fn  # type: ignore[method-assign]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--step-us", type=float, default=25.0, help="emulated physics [us/step]")
    parser.add_argument("--whole-run", type=float, default=0.0, help="[s] simulated; 0: skip")
    args = parser.parse_args()
    header, rows, poses, rate = recorded_run()
    period_ns = round(1e9 / rate)
    configs: dict[str, Callable[[Path], list[Sink]]] = {
        "Recorder only": lambda d: [],
        "+ MCAP": lambda d: [McapSink(d / "run.mcap", threaded=True)],
        "+ Rerun (save)": lambda d: [RerunSink(mode="save", path=d / "run.rrd")],
        "+ MCAP + Rerun": lambda d: [
            McapSink(d / "run.mcap", threaded=True),
            RerunSink(mode="save", path=d / "run.rrd"),
        ],
    }
    per_step: dict[str, dict[str, list[float]]] = {n: defaultdict(list) for n in configs}

    def once(name: str, make: Callable[[Path], list[Sink]], emulate: bool) -> None:
        out = per_step[name]
        waits: list[float] = []
        sleep_s = FEED_ROWS * args.step_us * 1e-6

        def physics() -> None:  # GIL-free, like a block stepped in C
            t0 = time.perf_counter()
            time.sleep(sleep_s)
            waits.append(time.perf_counter() - t0 - sleep_s)

        with tempfile.TemporaryDirectory() as tmp:
            sinks = make(Path(tmp))
            rec = Recorder(header, sinks, tf_rate_hz=rate, timestep=DT_NS * 1e-9)
            w0, c0 = time.perf_counter(), time.process_time()
            feed(rec, rows, poses, args.steps, period_ns, physics if emulate else None)
            rec.close("ok")
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        us = 1e6 / args.steps
        if emulate:
            out["GIL wait"].append(sum(waits) * us)
            return
        out["caller"].append(wall * us)
        out["CPU"].append(cpu * us)
        python_threads = 0.0
        for sink in sinks:
            kind = "MCAP" if isinstance(sink, McapSink) else "Rerun"
            python_threads += sink.thread_cpu_s  # type: ignore[attr-defined]
            out[f"{kind} thread"].append(sink.thread_cpu_s * us)  # type: ignore[attr-defined]
            for stage, s in getattr(sink, "stage_cpu_s", {}).items():  # (older sinks: none)
                out[f"{kind}: {stage}"].append(s * us)
        out["Python threads"].append(python_threads * us)

    with thread_cpu_recorded():
        for emulate in (False, True):
            for _ in range(args.repeats):
                for name, make in configs.items():
                    once(name, make, emulate)

    med = {n: {k: statistics.median(v) for k, v in d.items()} for n, d in per_step.items()}
    base = med["Recorder only"]
    widths = {t: header.topic_width(t) for t in header.topics}
    print(
        f"{args.steps} steps of pp_hold rows {widths} in {FEED_ROWS}-row blocks, "
        f"{len(header.body_names)} bodies at {rate:g} Hz; median of {args.repeats} rounds; "
        "us per physics step"
    )
    print(f"{'':18s}{'caller':>9s}{'CPU':>9s}{'+CPU':>9s}{'SDK thr.':>10s}{'GIL wait':>10s}")
    for name, m in med.items():
        # process CPU the sinks add that neither the caller nor a sink's Python thread spent
        sdk = m["CPU"] - base["CPU"] - m.get("Python threads", 0.0)
        print(
            f"{name:18s}{m['caller']:9.2f}{m['CPU']:9.2f}{m['CPU'] - base['CPU']:9.2f}"
            f"{sdk if name != 'Recorder only' else 0.0:10.2f}"
            f"{m['GIL wait'] - base['GIL wait']:10.2f}"
        )
    print(f"\nsink threads' CPU by stage ({args.step_us:g} us/step emulated physics in pass 2)")
    for name, m in med.items():
        stages = [k for k in m if ":" in k or k.endswith(" thread")]
        if stages:
            print(f"{name}: " + ", ".join(f"{k} {m[k]:.2f}" for k in stages))
    if args.whole_run > 0:
        whole_runs(args.whole_run, args.repeats)


def whole_runs(duration: float, repeats: int) -> None:
    """Wall and CPU time of whole `runner.run` calls of pp_hold, sinks off / on."""
    scenario = load_scenario("pp_hold", [f"run.duration={duration}"])
    steps = round(duration / scenario.model.timestep)
    configs: dict[str, Callable[[Any, Path], Recorder | None] | None] = {
        "no sinks": None,
        "MCAP": lambda s, d: make_recorder(s, d, rerun="off", mcap=True),
        "MCAP + Rerun (save)": lambda s, d: make_recorder(s, d, rerun="save", mcap=True),
    }
    wall: dict[str, list[float]] = defaultdict(list)
    cpu: dict[str, list[float]] = defaultdict(list)
    for _ in range(repeats):
        for name, sinks in configs.items():
            with tempfile.TemporaryDirectory() as tmp:
                w0, c0 = time.perf_counter(), time.process_time()
                run(scenario, out_dir=Path(tmp) / "run", sinks=sinks)
                wall[name].append((time.perf_counter() - w0) / steps * 1e6)
                cpu[name].append((time.process_time() - c0) / steps * 1e6)
    print(
        f"\nwhole runner.run of pp_hold, {duration:g} s ({steps} steps, "
        f"{scenario.model.integrator}, {scenario.controller.backend}), setup and close "
        f"included, median of {repeats}; us per step"
    )
    print(f"{'':22s}{'wall':>9s}{'CPU':>9s}{'+CPU':>9s}")
    base = statistics.median(cpu["no sinks"])
    for name in configs:
        c = statistics.median(cpu[name])
        print(f"{name:22s}{statistics.median(wall[name]):9.2f}{c:9.2f}{c - base:9.2f}")


if __name__ == "__main__":
    main()
