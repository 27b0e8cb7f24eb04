"""`linearize`: the closed loop of one scenario linearised at its equilibrium."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence

import numpy as np

from dualarm_sim.build import RunSetup, setup_run
from dualarm_sim.controllers.execution import SampledStepper, control_callback, queue_length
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
    sampled_period_map,
    semi_analytic_matrix,
)
from dualarm_sim.linearize.state import _state_labels, _tool_jacobian
from dualarm_sim.native.backend import CompiledStepper
from dualarm_sim.scenario import Scenario, load_scenario


def mean_loop(scenario: Scenario) -> Scenario:
    """The scenario whose closed loop `linearize` linearises: its sensor noise left out (the
    linearisation is of the mean loop; the noise would make the period map random)."""
    c = scenario.controller
    if not (c.sensor_noise_N or c.sensor_noise_Nm):
        return scenario
    c = dataclasses.replace(c, sensor_noise_N=0.0, sensor_noise_Nm=0.0)
    return dataclasses.replace(scenario, controller=c)


def _on_python(scenario: Scenario) -> Scenario:
    c = dataclasses.replace(scenario.controller, backend="python")
    return dataclasses.replace(scenario, controller=c)


def linearize(
    scenario: Scenario | str,
    overrides: Sequence[str] = (),
    *,
    cross_check: bool | None = None,
    eps: float = FD_EPS,
    setup: RunSetup | None = None,
) -> Linearization:
    """Linearise a scenario's closed loop at its final-setpoint equilibrium.

    ``scenario``: a Scenario, or a shipped name / .toml path loaded with ``overrides``.
    ``cross_check``: also compute A independently (continuous: own step FD vs
    mjd_transitionFD; sampled: the semi-analytic augmented matrix of the python reference vs
    the FD of the scenario's own period map); None = True.
    ``setup``: ``setup_run(scenario)`` already built by the caller (a sweep point's), used
    instead of a new one when the scenario has no sensor noise (`mean_loop` is the scenario
    itself); its controller is left at the final setpoint. Its data is not read but for ``act``.
    Raises ScenarioError for a scenario that cannot run.
    """
    t0 = time.perf_counter()
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario, overrides)
    mean = mean_loop(scenario)
    if setup is None or mean is not scenario:
        setup = setup_run(mean)
    scenario = mean
    model = setup.scene.model
    h = float(model.opt.timestep)
    eq = find_equilibrium(setup)
    base = _rest_data(setup, eq.qpos)
    check, check_method = None, None
    if setup.stepper.mode == "continuous":
        P, D = 1, 0
        # the compiled law is inside mj_step: a Python callback would only recompute it
        with control_callback(setup.controller if setup.backend == "python" else None):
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
        stepper = setup.stepper
        assert isinstance(stepper, (SampledStepper, CompiledStepper))  # mode == "sampled"
        P, D = stepper.period_steps, stepper.delay_steps
        chain = SensorChain.of(setup)
        queue, sensor_states = queue_length(P, D), chain.dim
        with control_callback(None):
            f, _ = sampled_period_map(setup, base)
            nx = 2 * model.nv + model.na
            steps = np.full(nx + queue * model.nu + sensor_states, FD_EPS_INPUT)
            steps[:nx] = eps
            A, A2 = _fd_of_map(f, steps), _fd_of_map(f, 2 * steps)
        if cross_check is None or cross_check:
            # the semi-analytic matrix of the python reference (its plant has ctrl inputs)
            ref = setup if setup.backend == "python" else setup_run(_on_python(scenario))
            ref_base = base if ref is setup else _rest_data(ref, eq.qpos)
            A_semi = semi_analytic_matrix(ref, ref_base, eps, FD_EPS_INPUT)
            check = float(np.max(np.abs(A - A_semi)) / np.max(np.abs(A)))
            check_method = "semi-analytic augmented matrix of the python reference (same eps)"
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
            "backend": setup.backend,
            **versions(),
        },
    )
