"""Moving references (THEORY section 7): the load path, the reference power P_ref, passivity,
and how the pair carries the load.

Runs are short paths (0.3-1.5 s of motion, RK4 at 1 ms). Every path starts with a rest
waypoint at 0.05 s: from rest at t = 0 a fast quintic onset (V ~ t^6) is beyond the one-sided
five-point stencil the monitor uses at the first steps (its error there is ~1e-3 of the local
power flow), a limit of the derivative estimate, not of the physics.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dualarm_sim.build import setup_run
from dualarm_sim.controllers.references import LoadPath
from dualarm_sim.linearize.api import linearize
from dualarm_sim.monitor.lyapunov import Geometry, potential
from dualarm_sim.monitor.verdict import AUDIT_REL_TOL
from dualarm_sim.runner import RunResult, run
from dualarm_sim.scenario import ScenarioError, load_scenario

# The carry of the band test: 0.1 m across, 0.1 m up and -0.2 rad about z.
CARRY = "offset=[0.0, 0.1, 0.1], angle=-0.2"
# Band of the internal force about its rest value (0 N: no squeeze) that a slow carry stays in
# (measured: -1.28 to +0.35 N over 1.5 s) and a fast one leaves (-18.6 N over 0.3 s).
BAND_N = 2.0


def _carry(out: Path, name: str, seconds: float, *extra: str) -> RunResult:
    path = f"targets.path=[{{t=0.05, offset=[0,0,0]}}, {{t={0.05 + seconds}, {CARRY}}}]"
    overrides = [path, f"run.duration={0.1 + seconds}", *extra]
    return run(load_scenario(name, overrides), out_dir=out, keep_series=True)


@pytest.fixture(scope="module")
def pp_slow(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    return _carry(tmp_path_factory.mktemp("slow"), "pp_transport", 1.5, "targets.squeeze=0")


@pytest.fixture(scope="module")
def pp_fast(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    return _carry(tmp_path_factory.mktemp("fast"), "pp_transport", 0.3, "targets.squeeze=0")


@pytest.fixture(scope="module")
def pf_carry(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    return _carry(tmp_path_factory.mktemp("pf"), "pf_transport", 0.6)


@pytest.fixture(scope="module")
def hetero_carry(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    """PF with a UR10e follower under a UR5e leader: the laws and the monitor do not care."""
    return _carry(tmp_path_factory.mktemp("het"), "pf_transport", 0.6, "model.follower_arm=ur10e")


def _relative_rms(result: RunResult, residual: np.ndarray) -> float:
    """The verdict's audit figure: rms(residual) / rms(power flows) over the audited steps."""
    f = result.monitor.series().fields
    audited = result.monitor.series().audited
    scale = np.abs(f["dVdt_predicted"]) + np.abs(f["P_known"]) + np.abs(f["dKdt"])
    return float(np.sqrt(np.mean(residual[audited] ** 2) / np.mean(scale[audited] ** 2)))


@pytest.mark.parametrize("name", ["pp_slow", "pp_fast", "pf_carry", "hetero_carry"])
def test_audit_closes_with_P_ref_and_fails_without(name: str, request) -> None:
    """RK4 at 1 ms: with P_ref booked the relative audit residual is <= 1e-5 (measured 6e-10
    slow PP, 4e-7 fast PP, ~1e-9 PF, also with a UR10e follower) and the run is certified
    (passivity while moving, the certificate after). Leaving P_ref out, the same figure
    exceeds the verdict's RK4 tolerance (1e-3): the term is real, not a rounding-level
    correction."""
    result: RunResult = request.getfixturevalue(name)
    s = result.summary
    assert s["status"] == "completed"
    assert s["audit_residual_rel_rms"] <= 1e-5, s["audit_residual_rel_rms"]
    assert s["verdict"] == "certified", s
    f = result.monitor.series().fields
    assert np.max(np.abs(f["P_ref"])) > 0.1  # [W]: the targets really put power in
    without = f["residual"] + f["P_ref"]  # the residual had P_ref not been booked
    assert _relative_rms(result, without) > AUDIT_REL_TOL["RK4"]


@pytest.mark.parametrize("name", ["pp_slow", "pf_carry"])
def test_P_ref_is_dV_dt_at_frozen_state(name: str, request) -> None:
    """P_ref = dV/dt with the state frozen and only the targets moving: a central difference
    in time of V's potential (eps = 1e-4 s; truncation eps^2/6 |U'''| ~ 1e-8 relative) at 20
    states during the motion agrees to 1e-6 relative of the largest |P_ref|."""
    result: RunResult = request.getfixturevalue(name)
    m, refs = result.monitor, result.setup.controller.references
    f = m.series().fields
    eps = 1e-4
    scale = np.max(np.abs(f["P_ref"]))
    moving = np.flatnonzero(np.abs(f["P_ref"]) > 0)
    for k in moving[:: max(len(moving) // 20, 1)]:
        geo = Geometry(p=m.p[k], R=m.R[k], p_G=m.p_G[k], R_G=m.R_G[k])
        seg = int(m.segment[k])
        U = [potential(m.form, geo, refs.setpoint_at(m.t[k] + d, seg)) for d in (eps, -eps)]
        fd = (U[0] - U[1]) / (2 * eps)
        assert abs(fd - f["P_ref"][k]) <= 1e-6 * scale, (k, fd, f["P_ref"][k])


def test_internal_force_band_slow_and_fast(pp_slow: RunResult, pp_fast: RunResult) -> None:
    """Targets moving as one rigid body keep the squeeze (0 N here) within BAND_N while the
    carry is slow; carried 5x faster, inertia makes the arms lag differently and the internal
    force leaves the band. Both figures come from summary.json's tracking block."""
    slow, fast = pp_slow.summary["tracking"], pp_fast.summary["tracking"]
    assert -BAND_N <= slow["internal_force_min_N"] <= slow["internal_force_max_N"] <= BAND_N
    assert max(-fast["internal_force_min_N"], fast["internal_force_max_N"]) > BAND_N
    # the pair trails the path by about a tenth of a second either way (kp/kv = 10 s^-1)
    assert 0.05 <= slow["lag_s"] <= 0.2 and slow["path_error_peak_m"] < fast["path_error_peak_m"]


def test_path_profile_and_target_twists() -> None:
    """Minimum-jerk waypoints are hit exactly at rest; the targets' twists from `rates` equal
    central differences of the moved targets (h = 1e-6 s: error ~1e-10 m/s)."""
    setup = setup_run(load_scenario("pp_transport"))
    refs = setup.controller.references
    path = refs.path
    assert isinstance(path, LoadPath)
    for t, off, angle in zip(path.times, path.offsets, path.angles, strict=True):
        p_L, R_L, v_L, w_L = path.state(t)
        np.testing.assert_allclose(p_L, path.centre + off, atol=1e-15)
        np.testing.assert_allclose(np.arctan2(R_L[1, 0], R_L[0, 0]), angle, atol=1e-15)
        assert np.all(v_L == 0) and np.all(w_L == 0)
    # The in-step law's one-state route equals the monitor's batched one (to round-off,
    # 1e-14 of the values: they must see the same targets or P_ref would not close the audit).
    times = np.linspace(0.0, 4.0, 41)
    batched = refs.gather_at(np.zeros(times.size, dtype=int), times)
    for i, t in enumerate(times):
        one = refs.setpoint_at(float(t))
        for name in ("p_1d", "R_1d", "p_2d", "R_2d", "F_d"):
            a, b = getattr(one, name), getattr(batched, name)[i]
            assert np.max(np.abs(a - b)) <= 1e-14 * max(np.max(np.abs(b)), 1.0), (name, t)
    h = 1e-6
    for t in (1.3, 2.2, 3.0):
        sp = refs.setpoint_at(t)
        twists, _ = refs.rates(sp, t)
        after, before = refs.setpoint_at(t + h), refs.setpoint_at(t - h)
        np.testing.assert_allclose(twists[:, :3], (after.p_d - before.p_d) / (2 * h), atol=1e-8)
        # angular: vee(Rdot R^T) for the leader target
        Rdot = (after.R_1d - before.R_1d) / (2 * h)
        W = Rdot @ sp.R_1d.T
        np.testing.assert_allclose(twists[0, 3:], [W[2, 1], W[0, 2], W[1, 0]], atol=1e-8)


def test_bad_paths_are_refused() -> None:
    """One line naming the key: a waypoint at t = 0 (the path starts at home there), times not
    increasing, a zero rotation axis, a path that leaves the arms' reach."""
    cases = {
        "targets.path[0].t": ["targets.path=[{t=0.0, offset=[0,0,0.1]}]"],
        "targets.path[1].t": ["targets.path=[{t=1.0, offset=[0,0,0]}, {t=0.5, offset=[0,0,0]}]"],
        "targets.path_axis": ["targets.path_axis=[0,0,0]"],
        "targets.path": ["targets.path=[{t=1.0, offset=[0.45,0,0.2]}]"],
    }
    for field, overrides in cases.items():
        with pytest.raises(ScenarioError) as err:
            setup_run(load_scenario("pp_transport", overrides))
        assert err.value.field == field, str(err.value)
        assert str(err.value).startswith(field) and "\n" not in str(err.value)


@pytest.mark.parametrize("name", ["pp_transport", "pf_transport", "pp_hetero_squeeze"])
def test_linearize_at_the_final_rest_pose(name: str) -> None:
    """`linearize` finds the rest state at the path's end (the carried, turned targets) and the
    closed loop there is stable."""
    lin = linearize(name)
    assert lin.verdict == "stable"
    final = setup_run(load_scenario(name)).controller.references.final
    assert lin.equilibrium.converged
    assert final.p_1d[2] == pytest.approx(0.40 + (0.15 if "transport" in name else 0.0))
