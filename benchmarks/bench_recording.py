"""Per-step cost of recording: no recording, Recorder alone, + MCAP, + Rerun (save), both.

Synthetic payload with ARCHITECTURE.md's ``/monitor`` (13 floats) and ``/control`` layout
(79 floats; ``--control-pad N`` adds an extra N-wide field, e.g. 23 for 102), 20 body poses at
``--tf-rate`` Hz, ``--steps`` steps of 1 ms. Each configuration runs ``--repeats`` times; the
table shows the median wall time per step including `close()` (the last block, the MCAP summary,
the ``.rrd`` footer), the increment over the bare loop, and the worst single step (the step
that fills a block and writes it).

    .venv/bin/python benchmarks/bench_recording.py [--steps 10000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import mujoco
import numpy as np

from dualarm_sim.recording import McapSink, Recorder, RerunSink, RunHeader, Sink

MONITOR = tuple(
    (name, 1)
    for name in (
        "V", "V_kinetic", "V_potential", "dVdt", "dVdt_predicted", "P_joint_damping",
        "P_saturation", "P_follower_damping", "P_injected", "P_known", "residual",
        "energy_mujoco_kinetic", "energy_mujoco_spring",
    )
)  # fmt: skip
CONTROL = (
    ("pose_error_leader", 6), ("pose_error_follower", 6), ("wrench_leader", 6),
    ("wrench_follower", 6), ("sensor_force", 3), ("sensor_torque", 3), ("internal_force", 1),
    ("qpos", 12), ("qvel", 12), ("tau", 12), ("saturated", 12),
)  # fmt: skip
N_BODIES = 20
DT = 0.001  # [s]


def synthetic_header(control_pad: int) -> RunHeader:
    """A header with a 20-body model (one capsule and one box per body)."""
    bodies = "".join(
        f'<body name="b{i}" pos="{0.1 * i} 0 0.5"><freejoint/>'
        f'<geom type="capsule" fromto="0 0 0 0 0 0.2" size="0.03"/>'
        f'<geom type="box" size="0.02 0.02 0.02" pos="0 0 0.2"/></body>'
        for i in range(N_BODIES)
    )
    spec = mujoco.MjSpec.from_string(f"<mujoco><worldbody>{bodies}</worldbody></mujoco>")
    model = spec.compile()
    mjb = np.zeros(mujoco.mj_sizeModel(model), np.uint8)
    mujoco.mj_saveModel(model, None, mjb)
    control = (*CONTROL, ("pad", control_pad)) if control_pad else CONTROL
    return RunHeader(
        run_name="bench",
        metadata={"purpose": "benchmark"},
        model_xml=spec.to_xml(),
        model_mjb=mjb.tobytes(),
        topics={"/monitor": MONITOR, "/control": control},
        body_names=tuple(f"b{i}" for i in range(N_BODIES)),
    )


def run_once(
    header: RunHeader,
    make_sinks: Callable[[Path], list[Sink]] | None,
    steps: int,
    tf_rate_hz: float,
    workdir: Path,
) -> tuple[float, float]:
    """One run; returns (wall time per step incl. close [us], worst step [ms])."""
    rng = np.random.default_rng(0)
    mon = rng.standard_normal((steps, header.topic_width("/monitor")))
    con = rng.standard_normal((steps, header.topic_width("/control")))
    pose = rng.standard_normal((steps // 10 + 2, N_BODIES, 7))
    worst = 0
    if make_sinks is None:  # the bare loop: same data access, nothing recorded
        start = time.perf_counter_ns()
        for i in range(steps):
            t0 = time.perf_counter_ns()
            rows = {"/monitor": mon[i], "/control": con[i]}
            if i % 10 == 0:
                _ = pose[i // 10]
            worst = max(worst, time.perf_counter_ns() - t0)
        total = time.perf_counter_ns() - start
        return total / steps / 1e3, worst / 1e6
    start = time.perf_counter_ns()
    rec = Recorder(header, make_sinks(workdir), tf_rate_hz=tf_rate_hz, timestep=DT)
    for i in range(steps):
        t0 = time.perf_counter_ns()
        t_ns = i * 1_000_000
        rows = {"/monitor": mon[i], "/control": con[i]}
        rec.append(t_ns, rows)
        if rec.pose_due(t_ns):
            rec.append_pose(t_ns, pose[i // 10])
        worst = max(worst, time.perf_counter_ns() - t0)
    rec.close("ok")
    total = time.perf_counter_ns() - start
    return total / steps / 1e3, worst / 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--tf-rate", type=float, default=100.0, help="[Hz]")
    parser.add_argument("--control-pad", type=int, default=0, help="extra /control floats")
    args = parser.parse_args()
    header = synthetic_header(args.control_pad)
    configs: dict[str, Callable[[Path], list[Sink]] | None] = {
        "no recording": None,
        "Recorder only": lambda d: [],
        "Recorder+MCAP": lambda d: [McapSink(d / "run.mcap")],
        "Recorder+Rerun(save)": lambda d: [RerunSink(mode="save", path=d / "run.rrd")],
        "Recorder+MCAP+Rerun": lambda d: [
            McapSink(d / "run.mcap"),
            RerunSink(mode="save", path=d / "run.rrd"),
        ],
    }
    widths = {t: header.topic_width(t) for t in header.topics}
    print(
        f"{args.steps} steps, {widths} floats/step, {N_BODIES} bodies at {args.tf_rate:g} Hz, "
        f"median of {args.repeats}"
    )
    results: dict[str, tuple[float, float]] = {}
    for name, make in configs.items():
        per_step, worst = [], []
        for _ in range(args.repeats):
            with tempfile.TemporaryDirectory() as tmp:
                us, ms = run_once(header, make, args.steps, args.tf_rate, Path(tmp))
                per_step.append(us)
                worst.append(ms)
        results[name] = (statistics.median(per_step), statistics.median(worst))
    base = results["no recording"][0]
    print(f"{'configuration':<24}{'us/step':>10}{'+us/step':>10}{'worst step [ms]':>17}")
    for name, (us, ms) in results.items():
        print(f"{name:<24}{us:>10.2f}{us - base:>10.2f}{ms:>17.2f}")


if __name__ == "__main__":
    main()
