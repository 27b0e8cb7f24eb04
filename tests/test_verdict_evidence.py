"""Verdicts that cannot be fooled (issue 12): coverage, growth, the discrete-time certificate,
preconditions and the separate `stability` answer.

Runs go through `runner.run` without sinks, into tmp_path, and are kept short; each test
states its tolerance or the measured number it rests on. The evidence functions are tested on
synthetic arrays first (no physics).
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from dualarm_sim import paths
from dualarm_sim.monitor.evidence import (
    audited_fraction,
    discrete_audit,
    energy_growth,
    limit_cycle,
)
from dualarm_sim.monitor.preconditions import Sampling, preconditions
from dualarm_sim.monitor.verdict import COVERAGE_MIN, GROWTH_REL_TOL, classify
from dualarm_sim.runner import run
from dualarm_sim.scenario import list_scenarios, load_scenario

SAMPLED = ["controller.mode=sampled"]
# The reproduction, shortened from 10 s to 1 s (still `certified` before issue 12,
# with V 0.022 J -> 592 J and 19 of 1001 states audited): 500 Hz, 16 ms output delay.
DELAYED = [*SAMPLED, "controller.rate_hz=500", "controller.delay_ms=16", "run.duration=1"]


def _run(tmp_path, name: str, *overrides: str) -> dict:
    out = tmp_path / f"run{len(list(tmp_path.iterdir()))}"
    return run(load_scenario(name, list(overrides)), out_dir=out).summary


# ------------------------------------------------------------------ evidence, synthetic arrays
def test_audited_fraction_counts_either_audit() -> None:
    audited = np.array([True, False, False, True])
    covered = np.array([False, True, False, False])
    assert audited_fraction(audited) == 0.5
    assert audited_fraction(audited, covered) == 0.75
    assert audited_fraction(np.zeros(0, dtype=bool)) == 0.0


def test_growth_is_net_of_booked_energy_and_separates_transients() -> None:
    """A booked jump of 1 J is no growth; an unbooked one is; a transient that decays again has
    no late rise, a sustained one does (exact arithmetic on these arrays)."""
    t = np.arange(8) * 0.1
    V = np.array([1.0, 0.5, 1.5, 1.2, 1.0, 0.8, 0.4, 0.3])  # a +1 J jump at state 2
    booked = np.zeros(8)
    booked[2] = 1.0
    assert energy_growth(V, booked, t).rise_J == 0.0
    g = energy_growth(V, np.zeros(8), t, late=0.25)
    assert g.rise_J == pytest.approx(1.0) and g.at_s == pytest.approx(0.2)
    assert g.late_rise_J == 0.0  # the last quarter (0.4, 0.3) stays below the earlier 0.5
    # The allowance: a rise within the summed per-step tolerance (+ floor) is no excess.
    allow = np.full(8, 0.6)  # [J] per step: 0.6 J over the one step of the 1 J rise
    g = energy_growth(V, np.zeros(8), t, allow_J=allow, floor_rel=0.0)
    assert g.excess_J == pytest.approx(0.4) and g.excess_at_s == pytest.approx(0.2)
    g = energy_growth(V, np.zeros(8), t, allow_J=allow, floor_rel=0.3)  # + 0.45 J
    assert g.excess_J <= 0.0 and g.excess_at_s is None
    rising = np.array([1.0, 0.9, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0])
    g = energy_growth(rising, np.zeros(8), t, late=0.25)
    assert g.late_rise_J == pytest.approx(6.0 - 0.9) and g.late_rel == pytest.approx(5.1 / 6.0)


def test_discrete_audit_sees_a_rise_over_a_period_not_inside_it() -> None:
    """V rises inside every period but falls from sample to sample: no increasing period; the
    same series shifted so that one period ends higher than it began: exactly that one."""
    P, h = 4, 1e-3
    n = 4 * P + 1
    k = np.arange(n)
    V = 1.0 - 0.01 * (k // P) + 0.004 * (k % P)  # saw-tooth, down 0.01 per period
    zero = np.zeros(n)
    powers = {name: zero for name in ("dVdt_predicted", "P_known", "P_sampling", "dKdt",
              "P_joint_damping", "P_follower_damping", "P_setpoint")}  # fmt: skip
    d = discrete_audit(V, powers, period_steps=P, h=h, rel_tol=1e-3, abs_tol_W=0.0, roundoff=0.0)
    assert d.periods == 4 and d.increasing == 0 and bool(d.covered.all())
    V2 = V.copy()
    V2[2 * P] += 0.05  # period 1 ends higher than it began, period 2 starts high and falls
    d2 = discrete_audit(V2, powers, period_steps=P, h=h, rel_tol=1e-3, abs_tol_W=0.0, roundoff=0.0)
    assert d2.increasing == 1 and d2.first_increase_s == pytest.approx(P * h)
    assert d2.max_excess_J == pytest.approx(0.04)


def test_limit_cycle_needs_saturation_and_no_decay() -> None:
    n = 800
    t = np.arange(n) * 1e-3
    steady = 1.0 + np.sin(2 * np.pi * 20 * t)
    decaying = 1.0 + np.exp(-20 * t) * np.sin(2 * np.pi * 20 * t)
    sat = np.ones(n, dtype=bool)
    kw = {"late": 0.25, "min_saturated": 0.1, "min_decay": 0.5}
    assert limit_cycle(steady, sat, **kw).found
    assert not limit_cycle(steady, np.zeros(n, dtype=bool), **kw).found
    assert not limit_cycle(decaying, sat, **kw).found


def test_classify_order() -> None:
    """Coverage below the threshold is inconclusive even when nothing was violated; an unmet
    precondition turns certified into consistent but never hides a violation."""
    ok = {"diverged": False, "found": True, "positive_definite": True, "closed": True,
          "coverage": 1.0, "violated": False, "unmet": ()}  # fmt: skip
    unmet = preconditions(
        strategy="pf", kf=np.array([1.0, 1.0, 1.01, 1.0, 1.0, 1.0]), load_mass=2.0,
        load_mass_estimate=None, V_positive_definite=True, saturated_steps=0,
        joint_power_injection=0.0, sampling=None,
    )  # fmt: skip
    unmet = tuple(c for c in unmet if not c.met)
    assert [c.name for c in unmet] == ["kf_isotropic"]
    assert classify(**ok) == "certified"
    assert classify(**{**ok, "coverage": COVERAGE_MIN - 1e-3}) == "inconclusive"
    assert classify(**{**ok, "unmet": unmet}) == "consistent"
    assert classify(**{**ok, "unmet": unmet, "violated": True}) == "violated"
    assert classify(**{**ok, "positive_definite": False}) == "indefinite"


def test_scalar_kf_is_isotropic_after_the_mean_round_off() -> None:
    """A scalar kf reaches the law as (kf, kf, kf, mean, mean, mean); the mean of three equal
    floats can differ from them by an ulp (kf = 3.1547867224 from a sweep grid): still
    isotropic. 1 % off is not."""
    kf = 3.1547867224
    kf6 = np.concatenate([np.full(3, kf), np.full(3, np.full(3, kf).mean())])
    common = {
        "strategy": "pf", "load_mass": 2.0, "load_mass_estimate": None,
        "V_positive_definite": True, "saturated_steps": 0, "joint_power_injection": 0.0,
        "sampling": None,
    }  # fmt: skip
    met = {c.name: c.met for c in preconditions(kf=kf6, **common)}
    assert met["kf_isotropic"]
    met = {c.name: c.met for c in preconditions(kf=kf6 * [1, 1, 1.01, 1, 1, 1], **common)}
    assert not met["kf_isotropic"]


def test_sampling_with_memory_is_an_unmet_precondition() -> None:
    common = {
        "strategy": "pp", "kf": np.ones(6), "load_mass": 2.0, "load_mass_estimate": None,
        "V_positive_definite": True, "saturated_steps": 0, "joint_power_injection": 0.0,
    }  # fmt: skip
    names = {c.name: c.met for c in preconditions(**common, sampling=Sampling(1, 0, False))}
    assert names["memoryless_controller"]
    for sampling in (Sampling(2, 8, False), Sampling(1, 0, True)):
        names = {c.name: c.met for c in preconditions(**common, sampling=sampling)}
        assert not names["memoryless_controller"]


# ------------------------------------------------------------------------------- whole runs
def test_delayed_sampled_run_is_never_certified_and_unstable(tmp_path) -> None:
    """The issue's case: audited over every period now (fraction 1), V rises over periods
    (measured: 310 of 500) and grows to the end, with the joints saturated in 99 % of the last
    quarter: violated, unstable, and the delay and the saturation named as unmet."""
    s = _run(tmp_path, "pp_hold", *DELAYED)
    assert s["verdict"] == "violated", s
    assert s["stability"] == "unstable"
    assert "energy growth" in s["stability_evidence"]
    assert "limit cycle" in s["stability_evidence"]
    assert s["audited_fraction"] == 1.0
    assert s["discrete_periods_increasing"] > 0
    assert s["V_growth_rel"] > 0.5
    assert not s["preconditions"]["memoryless_controller"]
    assert not s["preconditions"]["no_saturation"]


@pytest.mark.parametrize(
    "overrides, stability",
    [
        (["controller.delay_ms=20"], "diverged"),  # runs away at ~0.64 s
        (["controller.delay_ms=12", "controller.rate_hz=1000"], "unstable"),  # past 11.5 ms
    ],
)
def test_delayed_relatives_are_not_certified(tmp_path, overrides, stability) -> None:
    s = _run(tmp_path, "pp_hold", *DELAYED, *overrides)
    assert s["verdict"] != "certified", s
    assert s["stability"] == stability, s


@pytest.mark.parametrize("timestep", [0.001, 0.00025])
def test_stable_1khz_loop_is_certified_by_the_per_period_audit(tmp_path, timestep) -> None:
    """1 kHz ZOH, no delay: V never rises from sample to sample (per-period tolerance,
    verdict.py), at 1 ms (one physics step per period, no stencil fits: the discrete closure
    decides, measured 5.5e-3) and at 0.25 ms (four steps: in-interval dV/dt is positive at
    times, the ZOH injects energy, which is not a violation of the discrete certificate)."""
    s = _run(tmp_path, "pp_hold", *SAMPLED, f"model.timestep={timestep}", "run.duration=0.5")
    assert s["verdict"] == "certified", s
    assert s["stability"] in ("stable", "unknown")  # 0.5 s: settles at ~0.84 s
    assert s["discrete_periods"] == 500 and s["discrete_periods_increasing"] == 0
    assert s["audited_fraction"] == 1.0
    assert s["V_growth_rel"] <= GROWTH_REL_TOL
    assert all(s["preconditions"].values())


def test_delay_just_past_the_margin_is_not_certified(tmp_path) -> None:
    """1 kHz at 1 ms: `dualarm margin` brackets the delay boundary in [11, 12] ms (tests
    below). At 12 ms V grows over periods (rho 1.004 per period, +4.0 /s)."""
    s = _run(tmp_path, "pp_hold", *SAMPLED, "controller.delay_ms=12", "run.duration=1")
    assert s["verdict"] == "violated", s
    assert s["discrete_periods_increasing"] > 0


@pytest.mark.parametrize(
    "name, overrides, unmet",
    [
        ("pf_hold", ["controller.kf=[1.0, 1.0, 1.01]"], "kf_isotropic"),
        ("pp_hold", ["controller.load_mass_estimate=1.5"], "gravity_compensation_exact"),
        # buckling: |F*| L = 30 N * 0.3 m > kp_rot = 5 N m/rad (tests/test_paper_claims.py)
        ("pf_hold", ["controller.kp_rot=5.0", "controller.force_desired=60.0"],
         "V_positive_definite"),
    ],
)  # fmt: skip
def test_unmet_preconditions_are_named_and_not_certified(tmp_path, name, overrides, unmet):
    s = _run(tmp_path, name, *overrides, "run.duration=0.3")
    assert s["verdict"] != "certified", s
    assert s["preconditions"][unmet] is False
    assert unmet in s["preconditions_unmet"]
    others = [k for k, met in s["preconditions"].items() if not met]
    assert others == [unmet], others


def test_anisotropic_kf_that_still_decays_is_consistent(tmp_path) -> None:
    """kf within 1 % of scalar: the audit closes and V does not rise (PF's V uses the mean
    kf), so the run is `consistent`: true along it, proven by nothing."""
    s = _run(tmp_path, "pf_hold", "controller.kf=[1.0, 1.0, 1.01]", "run.duration=0.3")
    assert s["verdict"] == "consistent", s


def test_goldens_carry_the_new_fields() -> None:
    """Every shipped scenario's golden record has stability, coverage and preconditions; the
    two scenarios meant to fail the certificate do: realistic_sensor (noise: V rises over
    control periods) and sampled_delay (an output delay: consistent at best)."""
    records = {
        name: tomllib.loads((paths.GOLDEN_DIR / f"{name}.toml").read_text())["metrics"]
        for name, _ in list_scenarios()
    }
    for name, m in records.items():
        assert m["stability"] in ("stable", "unstable", "diverged", "unknown"), name
        assert 0.0 <= m["audited_fraction"] <= 1.0 and m["audited_fraction"] >= COVERAGE_MIN
        assert any(k.startswith("preconditions.") for k in m), name
    failing = sorted(n for n, m in records.items() if m["verdict"] != "certified")
    assert failing == ["realistic_sensor", "sampled_delay"], failing
    assert records["realistic_sensor"]["verdict"] == "violated"
    assert records["sampled_delay"]["verdict"] == "consistent"


NEW_FIELDS = (
    "stability", "stability_evidence", "audited_fraction", "V_growth_J", "V_growth_rel",
    "late_saturated_fraction", "discrete_periods", "discrete_periods_increasing",
    "discrete_first_increase_s", "discrete_max_excess_J", "discrete_residual_rel",
    "preconditions", "preconditions_unmet",
)  # fmt: skip


def test_new_summary_fields_are_reported_and_documented(tmp_path) -> None:
    """Every run reports them (continuous: the discrete ones are None), and the README's
    summary.json table names each."""
    s = _run(tmp_path, "pp_hold", "run.duration=0.1")
    assert set(NEW_FIELDS) <= set(s)
    assert s["discrete_periods"] is None and 0.0 < s["audited_fraction"] <= 1.0
    readme = (paths.PACKAGE_DIR.parent / "README.md").read_text()
    missing = [k for k in NEW_FIELDS if f"`{k}`" not in readme]
    assert not missing, missing


def test_limit_cycle_at_the_torque_limits_is_unstable(tmp_path) -> None:
    """PF, Euler at 1 ms, ks = 3e6 N/m, kr = ks/200: linearly unstable (boundary 2.92e6,
    tests/test_linearize.py), held by the wrist torque limits in a bounded oscillation, so the
    run completes; measured over 0.5 s: saturated in 56 % of the last quarter, V's swing not
    decaying (ratio 1). It must be called unstable, and never certified."""
    s = _run(
        tmp_path, "pp_hold", "model.integrator=Euler", 'controller.strategy="pf"',
        "model.ks=3e6", "model.kr=15000", "run.duration=0.5",
    )  # fmt: skip
    assert s["status"] == "completed"
    assert s["verdict"] != "certified"
    assert s["stability"] == "unstable"
    assert "limit cycle" in s["stability_evidence"]
    assert s["late_saturated_fraction"] > 0.1
