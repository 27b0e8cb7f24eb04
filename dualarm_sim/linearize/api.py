"""`linearize`: the closed loop of one scenario linearised at its equilibrium."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence

import numpy as np

from dualarm_sim.build import setup_run
from dualarm_sim.controllers.execution import SampledStepper, control_callback
from dualarm_sim.linearize.equilibrium import _rest_data, find_equilibrium
from dualarm_sim.linearize.jacobians import (
    FD_EPS,
    FD_EPS_INPUT,
    _is_rk4,
    _transition_fd,
    step_jacobians_fd,
)
from dualarm_sim.linearize.modes import _modes, _verdict
from dualarm_sim.linearize.results import Linearization
from dualarm_sim.linearize.sampled import (
    SensorChain,
    _fd_of_map,
    _queue_layout,
    law_jacobians,
    sampled_period_map,
    sampled_period_matrix,
)
from dualarm_sim.linearize.state import _state_labels, _tool_jacobian
from dualarm_sim.scenario import Scenario, load_scenario

# Cross-check the sampled period map by direct FD only when it costs at most this many steps.
CROSS_CHECK_MAX_STEPS = 20000


def linearize(
    scenario: Scenario | str,
    overrides: Sequence[str] = (),
    *,
    cross_check: bool | None = None,
    eps: float = FD_EPS,
) -> Linearization:
    """Linearise a scenario's closed loop at its final-setpoint equilibrium.

    ``scenario``: a Scenario, or a shipped name / .toml path loaded with ``overrides``.
    ``cross_check``: also compute A by the independent FD (continuous: own step FD vs
    mjd_transitionFD; sampled: direct FD of the augmented period map); None = when cheap
    (always for continuous; sampled if it costs <= CROSS_CHECK_MAX_STEPS physics steps).
    Raises ScenarioError for a scenario that cannot run.
    """
    t0 = time.perf_counter()
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario, overrides)
    if scenario.controller.mode == "sampled":
        # The sampled period map is built from the Python reference law (its Jacobians and
        # the plant's ctrl input matrix), which the compiled law equals to round-off.
        scenario = dataclasses.replace(
            scenario, controller=dataclasses.replace(scenario.controller, backend="python")
        )
    setup = setup_run(scenario)
    model = setup.scene.model
    h = float(model.opt.timestep)
    eq = find_equilibrium(setup)
    base = _rest_data(setup, eq.qpos)
    check, check_method = None, None
    if setup.stepper.mode == "continuous":
        P, D = 1, 0
        with control_callback(setup.controller):
            if _is_rk4(model):
                method = "step-FD"
                A = step_jacobians_fd(model, base, eps)[0]
                A2 = step_jacobians_fd(model, base, 2 * eps)[0]
            else:
                method = "transitionFD"
                A = _transition_fd(model, base, eps, False)[0]
                A2 = _transition_fd(model, base, 2 * eps, False)[0]
                if cross_check is None or cross_check:
                    A_own = step_jacobians_fd(model, base, eps)[0]
                    check = float(np.max(np.abs(A - A_own)) / np.max(np.abs(A)))
                    check_method = "own central FD of mj_step (same eps)"
        queue, sensor_states = 0, 0
    else:
        method = "sampled-augmented"
        assert isinstance(setup.stepper, SampledStepper)  # mode == "sampled"
        P, D = setup.stepper.period_steps, setup.stepper.delay_steps
        chain = SensorChain.of(setup)
        mats = []
        for k in (1.0, 2.0):
            e, e_u = k * eps, k * FD_EPS_INPUT
            K_x, K_w, H = law_jacobians(setup, base, e, e_u)
            if not chain.dim:
                K_x = K_x + K_w @ chain.D @ H  # the law sees the true wrench
            with control_callback(None):
                if _is_rk4(model):
                    A_s, B_s = step_jacobians_fd(model, base, e, with_ctrl=True, eps_u=e_u)
                else:
                    A_s, B_s = _transition_fd(model, base, e, True, e_u)
            assert B_s is not None  # with_ctrl: the input Jacobian is computed
            mats.append(
                sampled_period_matrix(
                    A_s, B_s, K_x, P, D, K_w=K_w, H=H, chain=chain if chain.dim else None
                )
            )
        A, A2 = mats
        queue = _queue_layout(P, D)[0]
        sensor_states = chain.dim
        cost = 2 * A.shape[0] * P
        if cross_check or (cross_check is None and cost <= CROSS_CHECK_MAX_STEPS):
            with control_callback(None):
                nx = 2 * model.nv + model.na
                steps = np.full(A.shape[0], FD_EPS_INPUT)
                steps[:nx] = eps
                A_direct = _fd_of_map(sampled_period_map(setup, base, chain), steps)
            check = float(np.max(np.abs(A - A_direct)) / np.max(np.abs(A)))
            check_method = "direct central FD of the augmented period map (same eps)"
    T = P * h
    A_norm = float(np.linalg.norm(A, 2))
    dA = float(np.linalg.norm(A - A2, 2))
    lam, modes = _modes(A, A2, T, model, _tool_jacobian(setup, eq.qpos))
    rho = float(np.max(np.abs(lam)))
    with np.errstate(divide="ignore"):
        growth = float(np.log(rho) / T) if rho > 0 else -math.inf
    from dualarm_sim.runner import versions

    return Linearization(
        scenario=scenario.name,
        A=A,
        method=method,
        period_s=T,
        timestep_s=h,
        period_steps=P,
        delay_steps=D,
        state_labels=_state_labels(model, sensor_states, queue),
        eigenvalues=lam,
        spectral_radius=rho,
        growth_rate_per_s=growth,
        margin=1.0 - rho,
        verdict=_verdict(modes),
        modes=tuple(modes),
        qpos=eq.qpos,
        qacc_residual=eq.qacc_residual,
        equilibrium=eq,
        fd_error=dA / max(A_norm, 1e-300),
        cross_check=check,
        cross_check_method=check_method,
        wall_time_s=time.perf_counter() - t0,
        info={
            "strategy": scenario.controller.strategy,
            "mode": scenario.controller.mode,
            "integrator": scenario.model.integrator,
            **versions(),
        },
    )
