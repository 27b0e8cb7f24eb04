"""Regenerate docs/paper_vs_testbed.md: each claim and equation of the paper, checked by runs.

    python docs/make_paper_vs_testbed.py            # ~1 minute on 2 cores

Every number in the document comes from a run or a computation made by this script; the
document names this command above each table.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import mujoco
import numpy as np

import dualarm_sim
from dualarm_sim import opspace
from dualarm_sim.runner import run
from dualarm_sim.scenario import load_scenario
from dualarm_sim.scene import SceneParams, build_scene

OUT = Path(__file__).with_name("paper_vs_testbed.md")
CMD = "`python docs/make_paper_vs_testbed.py`"


def summary(name: str, *overrides: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        return run(load_scenario(name, list(overrides)), out_dir=Path(tmp) / "run").summary


def fmt(x: object) -> str:
    if isinstance(x, float):
        return f"{x:.3g}"
    return "-" if x is None else str(x)


def table(header: list[str], rows: list[list[object]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def section_energy() -> str:
    rows = []
    for name, eq in (("pp_hold", "(4.46)"), ("pp_squeeze", "(4.46)"), ("pf_hold", "(4.59)"),
                     ("pf_force_step", "(4.59)")):  # fmt: skip
        s = summary(name, "run.duration=3")
        rows.append([name, eq, s["verdict"], s["audit_residual_rel_rms"], s["max_dVdt"]])
    return (
        "## dV/dt = predicted dissipation: (4.46) PP, (4.59) PF\n\n"
        "The paper's derivatives hold on the 6-D model once V is written as THEORY 4 does "
        "(PP: the (4.42) typo fixed; PF: the physical spring and `-F*^T p_g`). RK4, 1 ms, "
        "ks = 1e4, 3 s. Regenerate: "
        + CMD
        + "\n\n"
        + table(["scenario", "paper", "verdict", "residual rel rms", "max dV/dt [W]"], rows)
    )


def section_newton() -> str:
    scene = build_scene(SceneParams())
    m, d = scene.model, scene.make_data()
    d.qpos[scene.follower.qpos_adr] += 0.01  # stretch the spring
    mujoco.mj_forward(m, d)
    ks, L = scene.params.ks, scene.params.load_length
    # Force on each side from the tendon springs: J^T F per arm is qfrc_passive; the wrench
    # on the follower's tool point and on the load's grasp point must be opposite.
    p_G, p_2 = d.site_xpos[scene.grasp_site], d.site_xpos[scene.follower.tool_site]
    F_on_follower = ks * (p_G - p_2)
    rows = [
        ["testbed spring: |F_on_follower + F_on_load| [N]", 0.0, "by construction (tendons)"],
        ["paper (4.14)+(4.15): |F_1 + F_2| = 2 ks L [N]", 2 * ks * L, f"ks = {ks:g}, L = {L:g}"],
        ["testbed |F_s| at this stretch [N]", float(np.linalg.norm(F_on_follower)), ""],
    ]
    return (
        "## Newton's third law: (4.14)-(4.15)\n\n"
        "The paper's `F_1 = -ks(x_1 - x_2 - L)`, `F_2 = -ks(x_2 - x_1 - L)` do not sum to zero "
        "when L != 0. The testbed's spring acts with equal and opposite wrenches on the load and "
        "the follower (tests/test_opspace.py checks (4.9) on both arms with them). "
        "Regenerate: " + CMD + "\n\n" + table(["quantity", "value", "note"], rows)
    )


def section_skew() -> str:
    scene = build_scene(SceneParams())
    m, d = scene.model, scene.make_data()
    rng = np.random.default_rng(0)
    d.qvel[:] = rng.normal(size=m.nv) * 0.5
    mujoco.mj_forward(m, d)
    rows = []
    for arm in scene.arms:
        model_os = opspace.operational_space(m, d, arm, with_coriolis=True)
        h = 1e-6

        def Lam(q: np.ndarray, arm=arm) -> np.ndarray:
            dd = mujoco.MjData(m)
            dd.qpos[:] = q
            mujoco.mj_fwdPosition(m, dd)
            J_inv = np.linalg.inv(opspace.arm_jacobian(m, dd, arm))
            return J_inv.T @ opspace.arm_mass_matrix(m, dd, arm) @ J_inv

        Lam_dot = (Lam(d.qpos + h * d.qvel) - Lam(d.qpos - h * d.qvel)) / (2 * h)
        S = Lam_dot / 2 - model_os.mu
        rows.append([arm.name, float(np.linalg.norm(S)), float(np.linalg.norm(S + S.T) / 2)])
    return (
        "## Skew-symmetry instead of (4.40); the factor 2 of (4.29)\n\n"
        "(4.40) claims `D_dot/2 - H = 0`. It is not zero; it is skew-symmetric "
        "(`y^T (Lambda_dot/2 - mu) y = 0`), which is all the proof needs. (4.29)'s factor 2 is "
        "wrong: the two terms are transposes. Random state, qd ~ N(0, 0.5 rad/s). "
        "Regenerate: "
        + CMD
        + "\n\n"
        + table(["arm", "norm(Lambda_dot/2 - mu)", "norm of its symmetric part"], rows)
    )


def section_pf_force() -> str:
    rows = []
    for kf in (0.5, 1.0, 5.0):
        s = summary("pf_hold", f"controller.kf={kf}", "run.duration=8")
        rows.append([kf, 10.0, s["final_internal_force_N"], kf / (1 + kf) * 10.0, s["verdict"]])
    return (
        "## The force model (4.50)-(4.51) and the PF equilibrium\n\n"
        "The paper assumes the external force equals the force error, so `e_f -> 0` and the "
        "sensed force reaches `F_d`. With a physical spring, force-P control leaves a "
        "steady-state error: at the follower's equilibrium `Kf (F_d - F_c) = F_c`, so "
        "`F_c = kf/(1+kf) F_d`. PF, F_d = 10 N squeeze, 8 s. Regenerate: "
        + CMD
        + "\n\n"
        + table(["kf", "F_d [N]", "measured squeeze [N]", "kf/(1+kf) F_d [N]", "verdict"], rows)
    )


def section_isotropy() -> str:
    rows = []
    for kf in ("1.0", "[3.0, 0.5, 0.5]"):
        s = summary("pf_hold", f"controller.kf={kf}", "run.duration=3")
        rows.append([kf, s["verdict"], s["audit_residual_rel_rms"]])
    return (
        "## Isotropy of kf, needed by (4.55)\n\n"
        "V weights the follower's kinetic energy by `1/(1+kf)`; with per-axis gains no such "
        "scalar exists (Lambda_2 couples the axes) and the same V no longer describes the run. "
        "Regenerate: " + CMD + "\n\n" + table(["kf", "verdict", "residual rel rms"], rows)
    )


def section_squeeze() -> str:
    s = summary("pp_squeeze", "run.duration=4")
    ks, kp, delta = 1e4, 1e3, 0.01
    formula = ks * kp * delta / (kp + 2 * ks)
    rows = [
        [delta, s["final_internal_force_N"], formula, s["final_internal_force_N"] / formula - 1]
    ]
    return (
        "## PP equilibrium (THEORY 5)\n\n"
        "Internal force under a target mismatch delta: `ks kp delta / (kp + 2 ks)`. "
        "Regenerate: "
        + CMD
        + "\n\n"
        + table(["delta [m]", "measured [N]", "formula [N]", "relative error"], rows)
    )


def section_limits() -> str:
    rows = []
    cases = [
        ("stiff sensor 1e6, Euler 1 ms", "pf_hold", ["model.ks=1e6", "model.kr=2000",
                                                 "model.integrator=Euler", "run.duration=1"]),
        ("stiff sensor 1e7, Euler 1 ms", "pf_hold", ["model.ks=1e7", "model.kr=2e4",
                                                 "model.integrator=Euler", "run.duration=1"]),
        ("stiff sensor 1e6, Euler 5 ms", "pf_hold", ["model.ks=1e6", "model.kr=2000",
                                                 "model.integrator=Euler", "model.timestep=0.005",
                                                 "run.duration=1"]),
        ("stiff sensor, RK4 0.2 ms", "pf_stiff_sensor", ["run.duration=1"]),
        ("sampled 500 Hz + 2 ms delay", "sampled_delay", ["run.duration=3"]),
        ("sampled 100 Hz", "pf_hold", ["controller.mode=sampled", "controller.rate_hz=100",
                                       "model.timestep=0.0005", "run.duration=2"]),
        ("gravity model 1.5 kg for 2 kg", "pp_hold", ["controller.load_mass_estimate=1.5",
                                                      "run.duration=2"]),
        ("negative damping injected", "pp_hold", ["testing.joint_power_injection=30",
                                                  "run.duration=1"]),
        ("PF squeeze 200 N, kp_rot 5", "pf_hold", ["controller.force_desired=200",
                                                   "controller.kp_rot=5", "run.duration=2"]),
    ]  # fmt: skip
    for label, name, overrides in cases:
        s = summary(name, *overrides)
        rows.append(
            [label, s["status"], s["verdict"], s["stability"], s["first_violation_s"],
             s["audit_residual_rel_rms"], s["V_hessian_min_eig"], s["preconditions_unmet"]]
        )  # fmt: skip
    return (
        '## Where "always stable" stops being true\n\n'
        "The proof covers the continuous-time model with exact gravity compensation. The "
        "testbed reports each departure honestly (THEORY 6). Regenerate: "
        + CMD
        + "\n\n"
        + table(
            [
                "case",
                "status",
                "verdict",
                "stability",
                "first dV/dt > 0 [s]",
                "residual rel rms",
                "Hessian min eig",
                "unmet preconditions",
            ],
            rows,
        )
    )


def section_map() -> str:
    """PF with Euler at 1 ms over kf x ks: where the paper's 'always stable' stops."""
    import shutil

    from dualarm_sim.sweep import SweepSpec, make_map, plan_sweep, read_table, run_sweep

    grids = ("controller.kf=0.5:50:log6", "model.ks=1e4:1e7:log7")
    sets = ("model.integrator=Euler", "run.duration=1")
    with tempfile.TemporaryDirectory() as tmp:
        plan = plan_sweep(SweepSpec("pf_hold", grids=grids, sets=sets))
        result = run_sweep(plan, Path(tmp) / "s")
        png = make_map(result.sweep_dir, "controller.kf", "model.ks")
        shutil.copy(png, OUT.with_name("map_pf_euler_kf_ks.png"))
        _, rows = read_table(result.sweep_dir)
    unstable = [r["linearized_verdict"] == "unstable" for r in rows]
    diverged = [r["status"] == "diverged" for r in rows]
    agree = sum(u == d for u, d in zip(unstable, diverged, strict=True))
    held = sum(u and not d for u, d in zip(unstable, diverged, strict=True))
    missed = sum(d and not u for u, d in zip(unstable, diverged, strict=True))
    command = (
        "dualarm sweep pf_hold --grid 'controller.kf=0.5:50:log6' --grid "
        "'model.ks=1e4:1e7:log7' --set model.integrator=Euler --set run.duration=1"
    )
    counts = ", ".join(f"{k} {v}" for k, v in sorted(result.counts.items()))
    return (
        "## Stability map: PF, Euler at 1 ms, force gain x sensor stiffness\n\n"
        "The paper's proof has no timestep, no force-gain limit and no sensor stiffness limit. "
        f"A {len(rows)}-point sweep (`{command}`, regenerated by " + CMD + "): verdicts "
        f"{counts}; the linearised verdict (rho > 1) matches divergence at {agree} of "
        f"{len(rows)} points; at {held} the loop is linearly unstable but the run did not "
        "diverge within 1 s (the torque limits hold it in a bounded oscillation, or it grows "
        f"too slowly), at {missed} a linearly stable point diverged. First-order Euler leaves "
        "a large audit residual at high kf (inconclusive); where it closes, Euler's own energy "
        "error makes V rise (violated) well inside the linearly stable region.\n\n"
        "![PF Euler stability map](map_pf_euler_kf_ks.png)"
    )


def main() -> None:
    parts = [
        "# The paper versus the testbed\n",
        'Each claim and equation of the paper ("Stability Analysis using Dynamic Model of Two '
        'Industrial Robots Handling a Single Object"; conventions and errata in docs/THEORY.md) '
        "that "
        "the testbed checks, with the runs that check it. Generated by "
        + CMD
        + f" with dualarm-sim {dualarm_sim.__version__}, MuJoCo {mujoco.__version__}; "
        "do not edit by hand. Stability maps over parameter grids come from `dualarm sweep`.\n",
        section_energy(),
        section_squeeze(),
        section_pf_force(),
        section_isotropy(),
        section_newton(),
        section_skew(),
        section_limits(),
        section_map(),
    ]
    OUT.write_text("\n\n".join(parts) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
