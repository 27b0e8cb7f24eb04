"""The closed-loop linearisation (dualarm_sim/linearize/): its Jacobians against independent
finite differences and against the real steppers, its modes against the motion of a small
perturbation, and its verdict against the simulated outcome (shipped scenarios, a stiff-sensor
grid under Euler at 1 ms, slow and delayed sampled control).

Simulations are shortened to <= 1 s (physics runs); linearisations take 30-150 ms each.
"""

from __future__ import annotations

import json
import math

import mujoco
import numpy as np
import pytest

from dualarm_sim import cli
from dualarm_sim.build import setup_run
from dualarm_sim.controllers.execution import control_callback
from dualarm_sim.linearize import (
    SensorChain,
    _law_ctrl,
    _rest_data,
    _transition_fd,
    agrees,
    agrees_outcome,
    find_equilibrium,
    linearize,
    mean_loop,
    sampled_period_map,
    simulate,
    step_jacobians_fd,
)
from dualarm_sim.scenario import list_scenarios, load_scenario

SHIPPED = [name for name, _ in list_scenarios()]
EULER = 'model.integrator="Euler"'
SAMPLED = 'controller.mode="sampled"'


@pytest.fixture(autouse=True)
def _no_stray_callback():
    mujoco.set_mjcb_control(None)
    yield
    assert mujoco.get_mjcb_control() is None, "a control callback leaked out of a test"


def stiff(strategy: str, ks: float) -> list[str]:
    """Euler at 1 ms (the default timestep), pp_hold's kick, sensor ks [N/m], kr = ks / 200."""
    return [EULER, f'controller.strategy="{strategy}"', f"model.ks={ks}", f"model.kr={ks / 200}"]


# ------------------------------------------------------------------ Jacobians, methods
@pytest.mark.parametrize("integrator", ["Euler", "implicitfast"])
@pytest.mark.parametrize("case", ["pp_hold", "pf_stiff_sensor"])
def test_transition_fd_equals_own_fd_of_the_step_map(case: str, integrator: str) -> None:
    """mjd_transitionFD with the controller as callback == our central FD of mj_step.

    Same eps (1e-6): the same difference quotient, so they agree to round-off (measured
    2e-16 relative). At eps 1e-5 our FD differs by truncation O(eps^2 |f'''|) plus round-off
    O(ulp(q) / eps) = ~4e-11 of each state: measured <= 1e-9 relative, tolerance 1e-7.
    """
    setup = setup_run(load_scenario(case, [f'model.integrator="{integrator}"']))
    eq = find_equilibrium(setup)
    base = _rest_data(setup, eq.qpos)
    model = setup.scene.model
    with control_callback(setup.controller):
        A_tfd = _transition_fd(model, base, 1e-6, False)[0]
        A_own = step_jacobians_fd(model, base, 1e-6)[0]
        A_own5 = step_jacobians_fd(model, base, 1e-5)[0]
    scale = np.max(np.abs(A_tfd))
    assert np.max(np.abs(A_tfd - A_own)) <= 1e-12 * scale
    assert np.max(np.abs(A_tfd - A_own5)) <= 1e-7 * scale
    lin = linearize(setup.scenario)
    assert lin.method == "transitionFD"
    assert lin.cross_check is not None and lin.cross_check < 1e-12
    assert lin.A.shape == (2 * model.nv, 2 * model.nv)


def test_euler_closed_loop_is_open_loop_plus_law_jacobian() -> None:
    """Euler evaluates the callback once, at the step's start: A_closed = A_s + B_s K."""
    scenario = load_scenario("pf_hold", [EULER])
    setup = setup_run(scenario)
    base = _rest_data(setup, find_equilibrium(setup).qpos)
    from dualarm_sim.linearize import law_jacobians

    K_x, K_w, H = law_jacobians(setup, base)
    A_s, B_s = _transition_fd(setup.scene.model, base, 1e-6, True)
    A = linearize(scenario).A
    assert np.max(np.abs(A - (A_s + B_s @ (K_x + K_w @ H)))) <= 1e-8 * np.max(np.abs(A))


def test_rk4_uses_own_fd() -> None:
    """mjd_transitionFD refuses RK4: the own FD of mj_step (callback at every stage) is used,
    and it is consistent between eps and 2 eps (FD error ~4e-10)."""
    lin = linearize("pp_hold")
    assert lin.info["integrator"] == "RK4"
    assert lin.method == "step-FD"
    assert lin.cross_check is None
    assert lin.fd_error < 1e-8
    assert lin.verdict == "stable"


def test_sampled_matches_continuous_euler_at_one_step_period() -> None:
    """Sampled at 1/h with no delay is the continuous Euler loop (law once per step)."""
    cont = linearize("pp_hold", [EULER])
    samp = linearize("pp_hold", [EULER, SAMPLED, "controller.rate_hz=1000"])
    assert samp.method == "sampled-augmented"
    assert samp.A.shape == cont.A.shape  # no queue: D = 0
    assert np.max(np.abs(samp.A - cont.A)) <= 1e-8 * np.max(np.abs(cont.A))


@pytest.mark.parametrize(
    ("overrides", "period", "delay", "queue"),
    [
        ([], 8, 8, 1),  # sampled_delay: 500 Hz, 2 ms delay at 0.25 ms: D = P
        (["controller.delay_ms=1.0"], 8, 4, 1),  # D = P/2: the held ctrl is in the state
        (["controller.delay_ms=5.0"], 8, 20, 3),  # D = 2.5 P
        (["controller.delay_ms=0.0"], 8, 0, 0),
    ],
)
def test_sampled_gets_the_augmented_state(
    overrides: list[str], period: int, delay: int, queue: int
) -> None:
    """State = [x, FIFO of ceil(D/P) ctrl vectors]; the composed matrix equals the direct FD
    of the augmented period map (measured 2e-10 relative)."""
    lin = linearize("sampled_delay", overrides, cross_check=True)
    assert lin.method == "sampled-augmented"
    assert (lin.period_steps, lin.delay_steps) == (period, delay)
    assert lin.period_s == pytest.approx(period * 0.00025)
    assert lin.A.shape[0] == 24 + 12 * queue == len(lin.state_labels)
    assert lin.cross_check is not None and lin.cross_check < 1e-7


def test_sensor_chain_is_in_the_state() -> None:
    """realistic_sensor: 150 Hz filter and 1-sample sensor delay add 6 filter states; the
    noise is left out (linearisation of the mean loop)."""
    lin = linearize("realistic_sensor", cross_check=True)
    assert lin.A.shape[0] == 24 + 6
    assert [lab for lab in lin.state_labels if lab.startswith("sensor:")][:2] == [
        "sensor:Fx[n-1]",
        "sensor:Fy[n-1]",
    ]
    assert lin.cross_check is not None and lin.cross_check < 1e-7
    assert lin.verdict == "stable"


@pytest.mark.parametrize("backend", ["python", "compiled"])
@pytest.mark.parametrize(
    "overrides",
    [
        [],  # sampled_delay as shipped: D = P (RK4)
        [EULER, "controller.delay_ms=5.0"],  # D = 2.5 P: held ctrl + 2 queued
        [  # a sensor chain with filter and delay (noise off: deterministic)
            "controller.strategy='pf'",
            "controller.delay_ms=1.0",
            "controller.sensor_filter_hz=100.0",
            "controller.sensor_delay_ms=4.0",
        ],
    ],
)
def test_controller_memory_round_trip_continues_the_run(overrides: list[str], backend: str) -> None:
    """The period map sets the digital controller's memory (`memory` / `set_memory`, the same
    layout on both steppers) into a data and steps the one stepper: from the kicked initial
    state, read the state and the memory at a sample boundary, run on; then put both back
    into another data whose memory was forgotten (`restart`) and run again: the same
    trajectory, bit for bit (the same numbers, set where the stepper reads them)."""
    setup = setup_run(load_scenario("sampled_delay", [*overrides, f"controller.backend={backend}"]))
    model, stepper, d = setup.scene.model, setup.stepper, setup.data
    P = stepper.period_steps
    k0 = 6 * P
    for k in range(k0):
        stepper.step(model, d, k)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, d, state, spec)
    memory = stepper.memory(d)
    L = -(-stepper.delay_steps // P)
    ns = 0 if stepper.sensor_params is None else stepper.sensor_params.state_dim
    assert memory.shape == (ns + L * model.nu,)
    runs = []
    for again in (False, True):
        if again:
            d = mujoco.MjData(model)
            mujoco.mj_setState(model, d, state, spec)
            stepper.restart(d)
            stepper.set_memory(d, k0, memory)
        qpos = []
        for k in range(k0, k0 + 10 * P):
            stepper.step(model, d, k)
            qpos.append(d.qpos.copy())
        runs.append((np.array(qpos), stepper.memory(d)))
    assert np.array_equal(runs[0][0], runs[1][0]) and np.array_equal(runs[0][1], runs[1][1])
    assert np.max(np.abs(runs[0][0][-1] - runs[0][0][0])) > 1e-5  # it moved


def test_controller_memory_is_the_same_on_both_backends() -> None:
    """The same run on either backend: the memory read at the same boundary agrees to the
    backends' trajectory agreement (tests/test_native.py: 1e-9 relative)."""
    over = ["controller.delay_ms=5.0", "controller.sensor_filter_hz=100.0",
            "controller.sensor_delay_ms=4.0", "controller.strategy='pf'"]  # fmt: skip
    mem = {}
    for b in ("python", "compiled"):
        setup = setup_run(load_scenario("sampled_delay", [*over, f"controller.backend={b}"]))
        for k in range(40 * setup.stepper.period_steps):
            setup.stepper.step(setup.scene.model, setup.data, k)
        mem[b] = setup.stepper.memory(setup.data)
    scale = np.max(np.abs(mem["python"]))
    assert np.max(np.abs(mem["python"] - mem["compiled"])) <= 1e-9 * scale


@pytest.mark.parametrize("backend", ["python", "compiled"])
def test_period_map_rests_at_the_equilibrium(backend: str) -> None:
    """The map is taken about a fixed point: its rest memory (what the stepper holds after
    priming at the rest state) is the law's rest output and the chain at the rest wrench, and
    f(0) = 0. Measured: |f(0)| 4e-15 (the equilibrium's qacc residual ~4e-12 rad/s^2 over one
    1 ms period), memory exact; tolerances 1e-12 (state, rad and rad/s) and 1e-9 of the
    memory's scale (the two backends' law outputs differ at round-off)."""
    over = ["controller.delay_ms=1.0", f"controller.backend={backend}"]  # chain + queue
    setup = setup_run(mean_loop(load_scenario("realistic_sensor", over)))
    eq = find_equilibrium(setup)
    base = _rest_data(setup, eq.qpos)
    with control_callback(None):
        f, m0 = sampled_period_map(setup, base)
        z = f(np.zeros(2 * setup.scene.model.nv + m0.size))
    nx = 2 * setup.scene.model.nv
    u0, F0 = _law_ctrl(setup, _rest_data(setup, eq.qpos))
    chain = SensorChain.of(setup)
    assert chain.dim == 6 and m0.size == 6 + setup.scene.model.nu  # L = 1
    scale = max(1.0, float(np.max(np.abs(m0))))
    assert np.max(np.abs(m0 - np.concatenate([chain.rest(F0), u0]))) <= 1e-9 * scale
    assert np.max(np.abs(z[:nx])) <= 1e-12
    assert np.max(np.abs(z[nx:])) <= 1e-9 * scale


# ------------------------------------------------------------- modes vs real motion
def _modal_ratio(lin, setup, base, steps: int, mode: str) -> tuple[complex, complex]:
    """(lambda, c_N / c_0) for the most dangerous or slowest mode: start at the equilibrium +
    a 1e-7 perturbation along Re(eigenvector), run the real closed loop N periods
    (continuous: mj_step with the controller as callback; sampled: the scenario's own stepper
    through `sampled_period_map`, which sets state and controller memory, steps one period
    and reads both back) and project the deviation on the left eigenvector."""
    model = setup.scene.model
    nv = model.nv
    lam, V = np.linalg.eig(lin.A)
    target = (lin.most_dangerous if mode == "dangerous" else lin.slowest).eigenvalue
    i = int(np.argmin(np.abs(lam - target)))
    w = np.linalg.inv(V)[i]
    v = V[:, i].real
    delta = 1e-7 / np.max(np.abs(v))
    if lin.method == "sampled-augmented":
        with control_callback(None):
            f, _ = sampled_period_map(setup, base)
            z0 = delta * v
            z = z0
            for _ in range(steps):
                z = f(z)
        return complex(lam[i]), complex(w @ z) / complex(w @ z0)
    d = mujoco.MjData(model)
    mujoco.mj_copyData(d, model, base)
    mujoco.mj_integratePos(model, d.qpos, delta * v[:nv], 1.0)
    d.qvel[:] += delta * v[nv : 2 * nv]

    def coord() -> complex:
        dq = np.empty(nv)
        mujoco.mj_differentiatePos(model, dq, 1.0, base.qpos, d.qpos)
        return complex(w @ np.concatenate([dq, d.qvel]))

    c0 = coord()
    with control_callback(setup.controller):
        for _ in range(steps):
            mujoco.mj_step(model, d)
    return complex(lam[i]), coord() / c0


@pytest.mark.parametrize(
    ("name", "overrides", "mode", "steps"),
    [
        ("pp_hold", [EULER], "slowest", 300),
        ("pf_hold", [], "slowest", 300),  # RK4, own FD
        ("pp_hold", stiff("pp", 5e6), "dangerous", 12),  # the flip mode, lambda = -2.74
        ("sampled_delay", [], "slowest", 100),  # augmented: D = P
        ("sampled_delay", ["controller.backend=python"], "slowest", 100),  # python stepper
        ("pp_hold", [EULER, SAMPLED, "controller.rate_hz=100", "controller.delay_ms=25"],
         "dangerous", 20),  # unstable, D = 2.5 P
        ("realistic_sensor", [], "slowest", 100),  # sensor filter + delay in the state
    ],
)  # fmt: skip
def test_eigenvalue_is_the_motion_of_a_small_perturbation(
    name: str, overrides: list[str], mode: str, steps: int
) -> None:
    """The modal coordinate c of a small perturbation is multiplied by lambda per period in
    the real closed loop: c_N / c_0 = lambda^N. Measured: 8e-8 (Euler), 3e-7 (RK4), 2e-6 (the
    flip mode, amplified 1.8e5-fold), sampled 5e-7..7e-6 (either backend; the unstable
    delayed loop's mode grows 25-fold over 20 periods); tolerance 2e-5."""
    scenario = mean_loop(load_scenario(name, overrides))  # noise off, as linearize
    lin = linearize(scenario, cross_check=False)
    setup = setup_run(scenario)
    eq = find_equilibrium(setup)
    base = _rest_data(setup, eq.qpos)
    lam, ratio = _modal_ratio(lin, setup, base, steps, mode)
    err = abs(ratio / lam**steps - 1)
    print(f"{name} {overrides} {mode}: lambda {lam:.6f}, |c_N/c_0 / lambda^N - 1| = {err:.2g}")
    assert err <= 2e-5


# ------------------------------------------------------------ equilibrium and neutral modes
def test_equilibrium_matches_theory() -> None:
    """Newton's equilibrium: PP squeeze force ks kp delta / (kp + 2 ks) (THEORY section 5) and
    the PF force kf/(1 + kf) F_d (THEORY section 4), with a residual below 1e-9 rad/s^2."""
    from dualarm_sim.controllers.base import measure

    for name, expected in (("pp_squeeze", 1e4 * 1e3 * 0.01 / (1e3 + 2e4)), ("pf_hold", 5.0)):
        setup = setup_run(load_scenario(name))
        eq = find_equilibrium(setup)
        assert eq.found and eq.qacc_residual < 1e-9
        d = mujoco.MjData(setup.scene.model)
        d.qpos[:] = eq.qpos
        mujoco.mj_fwdPosition(setup.scene.model, d)
        state = measure(setup.scene.model, d, setup.scene)
        force = float(np.linalg.norm(state.F_s[:3]))
        assert force == pytest.approx(expected, rel=1e-6)


def test_kp_zero_gives_neutral_translation_modes() -> None:
    """PP with kp = 0: a 3-D manifold of equilibria (common translation of both tools), three
    eigenvalues at 1 (measured within 4e-10): verdict marginal, tool axes x, y, z."""
    lin = linearize("pp_hold", [EULER, "controller.kp=0"])
    assert lin.verdict == "marginal"
    assert lin.equilibrium.static_null_directions == 3
    neutral = lin.neutral_modes
    assert len(neutral) == 3
    assert all(abs(m.magnitude - 1) < 1e-9 for m in neutral)
    axes = {m.tool[0][0].split("/")[1] for m in neutral}
    assert axes == {"x", "y", "z"}
    assert lin.slowest is not None and lin.slowest.magnitude < 1 - 1e-3


def test_pf_kr_zero_gives_free_follower_rotation() -> None:
    """PF with kr = 0: the follower's rotation has neither stiffness nor damping — Jordan
    blocks at 1, which FD places only within ~2e-9 of 1 (its uncertainty, ~1e-8, widens the
    marginal band): marginal, neutral modes on the follower's wrists."""
    lin = linearize("pf_hold", [EULER, "model.kr=0"])
    assert lin.verdict == "marginal"
    assert lin.equilibrium.static_null_directions == 3
    assert lin.neutral_modes
    for m in lin.neutral_modes:
        assert m.joints[0][0].startswith("follower/wrist")


def test_pf_without_position_gain_has_no_equilibrium() -> None:
    """PF with kp = 0: nothing balances the follower's force on the leader; Newton stops
    (or would end at a wrist singularity) and says so."""
    lin = linearize("pf_hold", [EULER, "controller.kp=0"], cross_check=False)
    assert not lin.equilibrium.found


def test_fast_and_restores_the_callback() -> None:
    sentinel = setup_run(load_scenario("pp_hold")).controller
    mujoco.set_mjcb_control(sentinel)
    try:
        lin = linearize("pp_hold", cross_check=False)
        assert mujoco.get_mjcb_control() is sentinel
    finally:
        mujoco.set_mjcb_control(None)
    assert lin.wall_time_s < 1.0


# ------------------------------------------------------------------ agreement with runs
@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_agree_with_their_runs(name: str) -> None:
    """Every shipped scenario: linearised stable, and its run (<= 1 s, <= 2000 steps)
    completes and does not end in a saturated oscillation."""
    scenario = load_scenario(name)
    lin = linearize(scenario, cross_check=False)
    assert lin.equilibrium.found
    times = [s.t for s in scenario.targets.steps] + [s.t for s in scenario.controller.force_steps]
    last = max(times, default=0.0)  # keep every step, settle 0.5 s after the last one
    duration = min(scenario.run.duration, max(last + 0.5, min(1.0, 2000 * scenario.model.timestep)))
    sim = simulate(scenario, duration)
    assert lin.verdict == "stable"
    assert agrees(lin, sim), (lin.verdict, sim.status)
    assert agrees_outcome(lin, sim), (lin.verdict, sim.outcome)


@pytest.mark.parametrize(
    ("ks", "expected"),
    [(1e4, "stable"), (1e5, "stable"), (1e6, "stable"), (3e6, "stable"),
     (5e6, "unstable"), (1e7, "unstable")],
)  # fmt: skip
def test_stiff_sensor_grid_euler_1ms_pp(ks: float, expected: str) -> None:
    """Required: across the Euler stability boundary of a stiff sensor (PP, 1 ms, kr = ks/200;
    linearised boundary ks = 3.882e6 N/m), unstable exactly where the run diverges."""
    scenario = load_scenario("pp_hold", stiff("pp", ks))
    lin = linearize(scenario, cross_check=False)
    sim = simulate(scenario, 0.5)
    assert lin.verdict == expected
    assert sim.status == ("diverged" if expected == "unstable" else "completed")
    assert agrees(lin, sim) and agrees_outcome(lin, sim)


@pytest.mark.parametrize(
    ("ks", "expected", "outcome"),
    [
        (1e4, "stable", ("settled", "settling")),
        (2e6, "stable", ("settled", "settling")),
        (2.6e6, "stable", ("settled", "settling")),
        (3e6, "unstable", ("saturated-oscillation",)),  # the torque-limit band
        (3.5e6, "unstable", ("saturated-oscillation",)),
        (4e6, "unstable", ("diverged",)),
        (1e7, "unstable", ("diverged",)),
    ],
)
def test_stiff_sensor_grid_euler_1ms_pf(ks: float, expected: str, outcome: tuple) -> None:
    """PF, same grid (linearised boundary ks = 2.919e6 N/m). Between the boundary and ~3.7e6
    the unstable loop is caught by the wrist torque limits in a bounded oscillation: the run
    "completes" (strict rule disagrees) but saturates to its end (outcome rule agrees)."""
    scenario = load_scenario("pp_hold", stiff("pf", ks))
    lin = linearize(scenario, cross_check=False)
    sim = simulate(scenario, 0.5)
    assert lin.verdict == expected
    assert sim.outcome in outcome, sim.outcome
    assert agrees_outcome(lin, sim)
    assert agrees(lin, sim) == (outcome != ("saturated-oscillation",))


def test_linearised_boundary_lies_inside_the_grid() -> None:
    """Bisection of the linearised boundary (Euler, 1 ms, kr = ks/200): PP 3.8824e6,
    PF 2.9192e6 N/m; both inside the grids above."""
    for strategy, lo, hi in (("pp", 3.87e6, 3.89e6), ("pf", 2.91e6, 2.93e6)):
        assert linearize("pp_hold", stiff(strategy, lo), cross_check=False).verdict == "stable"
        assert linearize("pp_hold", stiff(strategy, hi), cross_check=False).verdict == "unstable"


@pytest.mark.parametrize(
    ("rate", "delay_ms", "expected", "status"),
    [
        (100.0, 0.0, "stable", "completed"),
        (100.0, 5.0, "stable", "completed"),  # D = P/2
        (100.0, 20.0, "unstable", "diverged"),  # D = 2 P
    ],
)
def test_slow_delayed_sampled_control(
    rate: float, delay_ms: float, expected: str, status: str
) -> None:
    """PP sampled at 100 Hz (Euler, 1 ms): stable without delay and with 5 ms; with 20 ms the
    loop is unstable (rho 1.157 per period, +14.6 /s) and the run diverges (at 0.6 s)."""
    scenario = load_scenario(
        "pp_hold", [EULER, SAMPLED, f"controller.rate_hz={rate}", f"controller.delay_ms={delay_ms}"]
    )
    lin = linearize(scenario, cross_check=False)
    assert lin.method == "sampled-augmented"
    sim = simulate(scenario, 1.0)
    assert lin.verdict == expected
    assert sim.status == status
    assert agrees(lin, sim) and agrees_outcome(lin, sim)


@pytest.mark.parametrize(
    ("overrides", "duration", "outcome"),
    [
        # 100 Hz, 10 ms delay: rho 1.11 per period (+10.5 /s), held by the torque limits
        ([EULER, SAMPLED, "controller.rate_hz=100", "controller.delay_ms=10"], 1.0,
         "saturated-oscillation"),
        # 50 Hz: rho 1.034 per period (+1.67 /s), growing unsaturated after 3 s (over 2 s the
        # decaying response to the initial kick still dominates the first half)
        ([SAMPLED, "controller.rate_hz=50"], 3.0, "growing"),
        # continuous, negative joint damping 2 N m s/rad: +1.44 /s
        (["testing.joint_power_injection=2"], 2.0, "growing"),
    ],
)  # fmt: skip
def test_unstable_runs_that_do_not_run_away(
    overrides: list[str], duration: float, outcome: str
) -> None:
    """Linearly unstable loops whose runs "complete": the torque limits hold them in a bounded
    oscillation, or they grow too slowly to run away within the run. The strict rule (status)
    disagrees; the outcome rule names what happened and agrees."""
    scenario = load_scenario("pp_hold", overrides)
    lin = linearize(scenario, cross_check=False)
    sim = simulate(scenario, duration)
    assert lin.verdict == "unstable"
    assert math.log(lin.spectral_radius) / lin.period_s == pytest.approx(lin.growth_rate_per_s)
    assert sim.status == "completed" and sim.outcome == outcome
    assert not agrees(lin, sim) and agrees_outcome(lin, sim)


# ---------------------------------------------------------------------------------- CLI
def test_cli_linearize_writes_json(tmp_path, capsys) -> None:
    out = tmp_path / "lin.json"
    code = cli.main(["linearize", "sampled_delay", "--set", "run.duration=0.2", "--json", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    assert "verdict" in text and "stable" in text and "sampled-augmented" in text
    data = json.loads(out.read_text())
    assert data["verdict"] == "stable"
    assert data["method"] == "sampled-augmented"
    assert len(data["A"]) == 36 and len(data["state_labels"]) == 36
    assert data["most_dangerous_mode"]["joints"][0][0].split("/")[0] in ("leader", "follower")
    assert 0 < data["spectral_radius"] < 1
    assert data["equilibrium"]["found"] is True


def test_cli_linearize_bad_input_exits_2(capsys) -> None:
    assert cli.main(["linearize", "pp_hold", "--set", "model.ks=-1"]) == 2
    assert "model.ks" in capsys.readouterr().err


def test_cli_linearize_simulate_compares(tmp_path, capsys) -> None:
    """--simulate runs the scenario and reports both agreement rules; the JSON is strict."""
    out = tmp_path / "lin.json"
    args = ["linearize", "pp_hold", *(f"--set={o}" for o in stiff("pp", 5e6))]
    assert cli.main([*args, "--simulate", "0.2", "--json", str(out)]) == 0
    assert "status agrees" in capsys.readouterr().out

    def refuse(token: str) -> None:
        raise ValueError(f"non-finite number {token} in the JSON")

    data = json.loads(out.read_text(), parse_constant=refuse)
    assert data["verdict"] == "unstable" and data["spectral_radius"] > 2.7
    assert data["most_dangerous_mode"]["frequency_hz"] == pytest.approx(500.0)  # Nyquist
    assert data["simulated"]["status"] == "diverged"
    assert data["agrees_with_simulation"] is True
