"""Closed-loop discrete-time linearisation at a scenario's equilibrium, and its stability verdict.

``dualarm linearize SCENARIO`` and `linearize` compute the Jacobian ``A`` of the closed-loop
map the runner actually iterates (one physics step in continuous mode, one control period in
sampled mode), its eigenvalues, the modes that matter and a verdict.

Equilibrium (`find_equilibrium`)
    Found, not simulated: Newton's method on ``qacc(q) = 0`` at ``qvel = 0`` with the
    controller installed as the control callback and the *final* setpoint (after every target
    and force step). ``d qacc / d q`` is a central finite difference (1e-6 rad in the tangent
    space, mj_integratePos); the step is a least-squares solve (on the equilibrium manifold of
    kp = 0 the minimum-norm step stays put), capped at 0.2 rad. Start: home with the leader
    moved by IK to its final target and the follower onto the leader's grasp frame (zero
    sensor stretch). Newton takes 1-5 iterations there (pp_squeeze: max|qacc| 60 -> 1.3 ->
    2e-2 -> 4e-7 -> 6e-12 rad/s^2), ~1-3 ms each. A stiff sensor curves the zero-stretch
    manifold so sharply that this can diverge (PF at ks >= 2.5e6 N/m: the first step from the
    guess raises the residual 80-fold); Newton then falls back to continuation: from home,
    where the zero-force setpoint at the home tool poses is an exact equilibrium, the setpoint
    is moved to the final one in fractions (0.25, doubled after a success, halved after a
    failure; PF at 3e6: 3 stages, 15 Newton iterations in all). Converged = the last Newton step
    < 1e-10 rad, within 0.5 rad of the start; "found" also asks for a regular configuration
    (sigma_min(J) >= SIGMA_MIN_SINGULAR): PF with kp = 0 has no equilibrium (nothing balances
    the follower's force on the leader) and unguarded Newton ends at a wrist singularity where
    J^T W = 0. The residual max|qacc| is reported (1e-12..1e-9 rad/s^2: round-off of the spring
    forces).
    Why not the final state of a run: a run must be long to settle (PF's slowest mode decays by
    1.5e-3 per ms), it never settles when the equilibrium is unstable — the case of interest —
    and an unstable run ends far away or at NaN.

Jacobian ``A`` (state ``dx = [dq (nv, tangent), dqd (nv), act (na)]``, mjd_transitionFD's)
    * continuous, Euler/implicitfast (method "transitionFD"): ``mjd_transitionFD(m, d, eps, 1,
      A, None, None, None)`` with the controller as control callback (`control_callback`,
      restored afterwards): the law sees the perturbed state, so ``A`` is the closed loop.
      Cross-check: our own central FD of ``mj_step`` (perturb qpos with mj_integratePos and
      qvel, step with the callback, difference with mj_differentiatePos against the unperturbed
      next state). Same difference quotient, so they agree to round-off: 2e-16 of max|A|.
    * continuous, RK4 (method "step-FD"): mjd_transitionFD refuses RK4, so our own FD of
      ``mj_step``; the callback runs at every stage, as in the run.
    * sampled (method "sampled-augmented": zero-order hold every P physics steps, output delay
      D steps): the map over one control period, from its start (before the sample), of the
      augmented state ``z = [dx, s, u_{j-L}, ..., u_{j-1}]``. ``L = ceil(D/P)`` ctrl vectors
      are still on their way: if D = n P they are the n queued outputs (u_{j-n} is applied for
      the whole period); otherwise u_{j-L} is still held for the first ``r = D mod P`` steps
      and u_{j-L+1} (the new sample when L = 1) takes over at step r. This is the minimal exact
      augmentation; augmenting per physics step gives the same eigenvalues plus zeros. ``s``
      is the sensor chain's state (controllers/sensing.py: first-order filter and sensor delay,
      clocked at the control rate, LTI by design; `SensorChain`); its noise is left out (the
      linearisation is of the mean loop: `mean_loop` zeroes it). The map is the scenario's
      own digital controller, on either backend (`sampled_period_map`): the stepper's memory
      (`SampledStepper.memory` / `CompiledStepper.memory`, controllers/execution.py: the
      sensor chain's state, then the L ctrl vectors on their way; the same layout for the
      Python objects and for the plugin state) and the mjData state are set before a sample
      boundary, the stepper steps P times, both are read back. The rest memory is what the
      stepper holds after the first full queue from the rest state. ``A`` is the central FD
      of that map. Cross-check: the same matrix assembled exactly from the per-step
      Jacobians at the equilibrium of the python reference (`semi_analytic_matrix`: every
      step of a period starts from the same fixed point with the same held ctrl): ``(A_s,
      B_s)`` from mjd_transitionFD with no callback (own FD for RK4), and the law's
      Jacobians (central FD of `Controller.evaluate` with the wrench it sees pinned or
      perturbed): ``x' = A_s^P x + sum_i A_s^(P-1-i) B_s u_applied(i)``. They agree to
      2e-10 of max|A| (sampled_delay, either backend), 3e-12 (realistic_sensor); the FD's
      own error (A(eps) - A(2 eps)) is 3e-10 of ||A||. Cost: 4 n P physics steps for n
      augmented states (sampled_delay: 36 states, 8 steps per period, 0.1-0.2 s).
    FD steps: 1e-6 for states (rad, rad/s); 1e-3 N m for ctrl and 1e-3 N for the sensed wrench,
    inputs the map is (nearly) linear in, where 1e-6 would leave 2e-10 of round-off in B that
    the PF law's gain (~2e3) amplifies to 1e-7 in B K.

Verdict
    ``rho`` = spectral radius of ``A`` (per step, or per control period T = P h); also
    ``log(rho)/T`` [1/s]. The FD error: ``A`` is computed again at twice the steps; ``dA =
    A(eps) - A(2 eps)`` (1e-10..1e-9 of ||A||: round-off of the state over 2 eps; truncation
    ~eps^2 is far below) gives each eigenvalue's uncertainty, the larger of its first-order
    change ``|w_i^H dA v_i|`` (left/right eigenvectors, w_i^H v_i = 1) and the distance to the
    nearest eigenvalue of A(2 eps). "stable" if every ``|lambda_i| < 1 - tol_i``, "unstable" if
    some ``|lambda_i| > 1 + tol_i``, else "marginal", with ``tol_i = max(1e-9, 2 uncertainty_i)``.
    For simple eigenvalues near 1 the uncertainty is 1e-10..1e-9 and this is the plain
    ``rho`` vs 1 +- 1e-9 rule; it widens only for defective ones: a free, undamped direction
    (PF with kr = 0: the follower's rotation has neither stiffness nor damping) is a Jordan
    block at lambda = 1 that FD can only place within ~2e-9 of 1 (its uncertainty: ~1e-8).
    Modes inside their band are "neutral". All joints are actuated, so there are no rigid-body
    zero modes, but kp = 0 (a 3-D manifold of equilibria, common translation of both tools:
    three lambda = 1, measured within 4e-10) and kr = 0 under PF (free follower rotation) give
    them; the null space of ``d qacc / d q`` at the equilibrium (``static_null_directions``, 3
    in both cases) counts them independently.

Modes: per eigenvalue (one of each conjugate pair) the equivalent continuous eigenvalue
``s = log(lambda) / T``, frequency ``|Im s| / 2 pi`` [Hz] (a negative real lambda, the flip
instability of an explicit step on a too-stiff spring, sits at the Nyquist frequency 1/(2T)),
damping ratio ``-Re s/|s|``, the joints that dominate the eigenvector's ``dq`` part (share of
its squared norm, names like "follower/wrist_3") and the tool axes it moves (``|J dq|`` per
unit ``|dq|``: m/rad for x, y, z and rad/rad for rx, ry, rz, world axes). "slowest" = largest
``|lambda|`` below the stable band, "most dangerous" = largest ``|lambda|``. Checked against
motion: a 1e-7 perturbation along a mode, run through the real closed loop, has its modal
coordinate multiplied by lambda^N to 8e-8..4e-6 (continuous and sampled, with the flip mode).

Agreement with the simulated outcome (`simulate`; `agrees`: linearised "unstable" <=> the run
diverged). Every shipped scenario: stable, and its run completes. Euler at 1 ms, pp_hold's
kick, kr = ks/200: PP is linearly unstable above ks = 3.8824e6 N/m (flip mode -1.39 per step at
4e6, -2.74 at 5e6) and its runs diverge exactly there (4e6: at 18 ms; 3.8e6 completes). PF's
boundary is ks = 2.9192e6 and its runs diverge from 4e6, but at 3e6 and 3.5e6 the unstable loop
is caught by the wrist torque limits in a bounded oscillation: the run "completes" (no runaway
speed), saturating to its end. Sampled PP at 100 Hz alike: a 20 ms delay diverges (rho 1.157
per period), 10 ms oscillates against the limits (rho 1.11). A slow instability (sampled at
50 Hz: +1.67 /s; negative joint damping 2 N m s/rad: +1.44 /s) completes a 2-3 s run without
running away. These are real differences between "unstable equilibrium" and "runaway within
the run", not errors of either: `Simulated.outcome` names them ("saturated-oscillation",
"growing") and `agrees_outcome` counts them as lost, which agrees on every case above.

Runtime (2 cores at load ~2, 12 dof): setup_run 15-30 ms, Newton 2-25 ms, A at two FD steps
5-40 ms, the cross-check 0-30 ms: 45-75 ms per shipped scenario, best of 3. Sampled, since
the map steps the real stepper (4 n P steps: 1152 for sampled_delay): 65-165 ms per shipped
sampled scenario on either backend, best of 3 (measured at load ~6).

Layout: `results` (Mode, Equilibrium, Linearization), `state` (state conventions, labels, tool
Jacobian), `equilibrium` (find_equilibrium), `jacobians` (one-step maps: own FD and
mjd_transitionFD), `sampled` (SensorChain, law Jacobians, delay queue, period map), `modes`
(eigen-analysis, verdict), `api` (linearize), `compare` (simulate, agrees), `command` (the CLI).
"""

from __future__ import annotations

from dualarm_sim.linearize.api import linearize, mean_loop
from dualarm_sim.linearize.command import add_linearize_parser, cmd_linearize, print_report
from dualarm_sim.linearize.compare import (
    GROWING_RATIO,
    LATE_FRACTION,
    Simulated,
    agrees,
    agrees_outcome,
    simulate,
)
from dualarm_sim.linearize.equilibrium import (
    CONTINUATION_MIN_STEP,
    NEWTON_EPS,
    NEWTON_MAX_ITER,
    NEWTON_MAX_STEP,
    NEWTON_MAX_TRAVEL,
    NEWTON_STEP_TOL,
    NULL_REL_TOL,
    find_equilibrium,
)
from dualarm_sim.linearize.equilibrium import _rest_data as _rest_data
from dualarm_sim.linearize.jacobians import FD_EPS, FD_EPS_INPUT, step_jacobians_fd
from dualarm_sim.linearize.jacobians import _transition_fd as _transition_fd
from dualarm_sim.linearize.modes import CONTROLLER_STATE, TOOL_AXES
from dualarm_sim.linearize.results import (
    METHODS,
    UNCERTAINTY_FACTOR,
    VERDICT_TOL,
    Equilibrium,
    Linearization,
    Mode,
)
from dualarm_sim.linearize.sampled import (
    SensorChain,
    law_jacobians,
    sampled_period_map,
    sampled_period_matrix,
    semi_analytic_matrix,
)
from dualarm_sim.linearize.sampled import _law_ctrl as _law_ctrl

__all__ = [
    "CONTINUATION_MIN_STEP",
    "CONTROLLER_STATE",
    "FD_EPS",
    "FD_EPS_INPUT",
    "GROWING_RATIO",
    "LATE_FRACTION",
    "METHODS",
    "NEWTON_EPS",
    "NEWTON_MAX_ITER",
    "NEWTON_MAX_STEP",
    "NEWTON_MAX_TRAVEL",
    "NEWTON_STEP_TOL",
    "NULL_REL_TOL",
    "TOOL_AXES",
    "UNCERTAINTY_FACTOR",
    "VERDICT_TOL",
    "Equilibrium",
    "Linearization",
    "Mode",
    "SensorChain",
    "Simulated",
    "add_linearize_parser",
    "agrees",
    "agrees_outcome",
    "cmd_linearize",
    "find_equilibrium",
    "law_jacobians",
    "linearize",
    "mean_loop",
    "print_report",
    "sampled_period_map",
    "sampled_period_matrix",
    "semi_analytic_matrix",
    "simulate",
    "step_jacobians_fd",
]
