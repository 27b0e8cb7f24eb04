"""The bounded monitor: a run that keeps only windows of its states (what CLI runs do) gives
the same rows, summary and verdict as one that keeps its whole history.

The runs span several windows (a window holds ~1016 states: two 500-state blocks and the
stencils' look-behind): the rows are dropped and the statistics accumulated block by block
(monitor/statistics.py), across a setpoint step, a sampled run's hold intervals and a
violated run's positive dV/dt. Equality is exact (bit for bit) unless a line says otherwise.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dualarm_sim.monitor.energy_monitor import EnergyMonitor, MonitorSeries
from dualarm_sim.monitor.verdict import (
    AUDIT_REL_TOL,
    POS_ABS_TOL_W,
    ROUNDOFF,
    audit_statistics,
    convergence_time,
    decide,
)
from dualarm_sim.runner import RunResult, run, sampling_of
from dualarm_sim.scenario import load_scenario

CASES = {
    # setpoint step at 2.2 s, after two windows were dropped
    "pp_step": ("pp_step", ["run.duration=2.6",
                            "targets.steps=[{t = 2.2, offset = [0.0, 0.0, 0.03]}]"]),
    # 0.25 ms steps, 500 Hz hold: 6400 states, hold intervals cut by every window
    "sampled": ("sampled_delay", ["run.duration=1.6"]),
    # pumped energy: positive dV/dt over many windows
    "violated": ("pp_hold", ["testing.joint_power_injection=2", "run.duration=2.5"]),
    # force step at 1.5 s (a jump booked in a row that windows later reuse: stale rows of
    # a dropped window must read as fresh zeros)
    "force_step": ("pf_force_step", []),
    # moving targets from 1 s on: P_ref booked, tracking figures over ~1500 moving states
    "transport": ("pp_transport", ["run.duration=2.5"]),
}  # fmt: skip
# Verdict fields every case must report (the evidence streamed through the windows).
EVIDENCE_KEYS = ("stability", "stability_evidence", "audited_fraction", "V_growth_J",
                 "V_growth_rel", "late_saturated_fraction", "discrete_periods",
                 "discrete_periods_increasing", "discrete_residual_rel", "preconditions",
                 "preconditions_unmet")  # fmt: skip


class _Rows:
    """A recorder stand-in that keeps every block of rows the runner hands over."""

    def __init__(self) -> None:
        self.t: list[np.ndarray] = []
        self.rows: dict[str, list[np.ndarray]] = {"/monitor": [], "/control": []}

    def pose_due(self, t_ns: int) -> bool:
        return False

    def poses_due(self, t_ns: np.ndarray) -> np.ndarray:
        return np.zeros(0, dtype=np.intp)

    def append_pose(self, t_ns: int, pose: np.ndarray) -> None:
        raise AssertionError("no poses were asked for")

    def append_block(self, t_ns: np.ndarray, rows: dict[str, np.ndarray]) -> None:
        self.t.append(t_ns.copy())
        for topic, block in rows.items():
            self.rows[topic].append(block.copy())

    def close(self, status: str) -> None:
        self.status = status


def _run(tmp_path: Path, case: str, keep: bool) -> tuple[RunResult, _Rows]:
    name, overrides = CASES[case]
    probe = _Rows()
    result = run(
        load_scenario(name, overrides),
        out_dir=tmp_path / f"{case}-{keep}",
        sinks=lambda setup, d: probe,
        keep_series=keep,
    )
    return result, probe


def _without_wall_time(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k != "wall_time_s"}


@pytest.mark.parametrize("case", list(CASES))
def test_bounded_windows_give_the_rows_summary_and_verdict_of_the_whole_history(
    tmp_path: Path, case: str
) -> None:
    bounded, rows_b = _run(tmp_path, case, keep=False)
    whole, rows_w = _run(tmp_path, case, keep=True)
    n = whole.monitor.n_observed
    # Windows were dropped (the last one starts past 1000 states) and it holds < half the run.
    assert bounded.monitor.base >= n - len(bounded.monitor.segment) > 1000
    assert len(bounded.monitor.segment) < n / 2
    with pytest.raises(RuntimeError, match="keep_series"):
        bounded.monitor.series()

    # Every row handed to the sinks, bit for bit.
    for topic in rows_w.rows:
        a, b = np.concatenate(rows_b.rows[topic]), np.concatenate(rows_w.rows[topic])
        assert a.shape == (n, b.shape[1]) and a.tobytes() == b.tobytes(), topic
    assert np.concatenate(rows_b.t).tobytes() == np.concatenate(rows_w.t).tobytes()

    # The summary (everything but the wall time), streamed vs whole history.
    assert _without_wall_time(bounded.summary) == _without_wall_time(whole.summary)
    if case == "pp_step":
        assert [j["t_s"] for j in bounded.summary["setpoint_jumps"]] == [2.2]
    if case == "violated":
        assert bounded.summary["verdict"] == "violated"
        assert bounded.summary["frac_steps_dVdt_positive"] > 0.1
    if case == "sampled":
        assert bounded.summary["discrete_periods"] > 500  # the per-period audit ran
    if case == "transport":
        assert bounded.summary["tracking"]["path_error_peak_m"] > 0  # figures from the record
    for key in EVIDENCE_KEYS:
        assert key in bounded.summary, key

    # decide() on the whole series (one block) equals the verdict streamed block by block.
    setup, series = whole.setup, whole.monitor.series()
    from_series = decide(
        series,
        form=bounded_form(whole),
        scene=setup.scene,
        final_setpoint=setup.controller.references.setpoint_at(
            whole.summary["steps"] * series_h(whole)
        ),
        q_final=setup.data.qpos.copy(),
        q_home=setup.scene.q_home,
        integrator=setup.scenario.model.integrator,
        diverged=False,
        sampling=sampling_of(setup),
    )
    for key, value in from_series.as_dict().items():
        assert key in bounded.summary, key
        assert bounded.summary[key] == value or (
            isinstance(value, float) and np.isnan(value) and np.isnan(bounded.summary[key])
        ), key
    assert from_series.verdict == bounded.summary["verdict"]


def series_h(result: RunResult) -> float:
    return float(result.setup.scene.model.opt.timestep)


def bounded_form(result: RunResult):
    """The run's Lyapunov form, as the runner builds it."""
    from dualarm_sim.monitor.lyapunov import LyapunovForm

    setup = result.setup
    return LyapunovForm(
        strategy=setup.controller.lyapunov,
        gains=setup.controller.gains,
        ks=setup.scene.params.ks,
        kr=setup.scene.params.kr,
        p_G_home=setup.home.p_G,
    )


def _reference_statistics(series: MonitorSeries, h: float, tol_rel: float) -> dict[str, float]:
    """The statistics by their definitions (verdict.py) on whole arrays, written out."""
    f = series.fields
    V, dVdt = f["V"], f["dVdt"]
    aud = series.audited & np.isfinite(dVdt)
    scale = np.abs(f["dVdt_predicted"]) + np.abs(f["P_known"]) + np.abs(f["dKdt"])
    n = len(V)
    window = [np.arange(max(k - 4, 0), min(k + 5, n)) for k in range(n)]
    ws = np.array([np.max(scale[w]) for w in window])
    vloc = np.array([np.max(np.abs(V[w])) for w in window])
    excess = np.where(aud, dVdt - (tol_rel * ws + POS_ABS_TOL_W + ROUNDOFF * vloc / h), -np.inf)
    positive = excess > 0
    floor = POS_ABS_TOL_W + ROUNDOFF * np.max(np.abs(V)) / h
    res, ref = f["residual"][aud], scale[aud]
    return {
        "n_positive": int(np.count_nonzero(positive)),
        "first_violation_s": float(series.t[np.argmax(positive)]) if positive.any() else None,
        "max_excess": float(np.max(excess[aud])),
        "max_dVdt": float(np.max(dVdt[aud])),
        "rel_rms": float(np.sqrt(np.mean(res**2)) / max(np.sqrt(np.mean(ref**2)), floor)),
        "rel_max": float(np.max(np.abs(res)) / max(np.max(np.abs(ref)), floor)),
        "V_min": float(np.min(V)),
        "converged_at_s": convergence_time(series),
    }


@pytest.fixture(scope="module")
def settling(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    """A run with a setpoint jump that then settles (certified, converged at ~1.07 s)."""
    step = "targets.steps=[{t = 0.3, offset = [0.0, 0.0, 0.01]}]"
    scenario = load_scenario("pp_step", ["run.duration=1.5", step])
    return run(scenario, out_dir=tmp_path_factory.mktemp("settling") / "run", keep_series=True)


@pytest.mark.parametrize("block", [1, 3, 7, 500, 4096, 10**6])
def test_statistics_do_not_depend_on_the_block_split_and_match_their_definitions(
    settling: RunResult, block: int
) -> None:
    """AuditStatistics fed in blocks of any length gives bit-identical statistics, equal to
    the definitions evaluated on whole arrays (the rms to 1e-12 relative: numpy's mean sums
    in another order; everything else exactly)."""
    result = settling
    series = result.monitor.series()
    h = series_h(result)
    integrator = result.setup.scenario.model.integrator
    one = audit_statistics(integrator, h)
    one.feed(series.fields, series.audited, series.speed, series.p_tool)
    one.finish()
    split = audit_statistics(integrator, h)
    for lo in range(0, len(series.t), block):
        sl = slice(lo, lo + block)
        split.feed(
            {k: v[sl] for k, v in series.fields.items()},
            series.audited[sl],
            series.speed[sl],
            series.p_tool[sl],
        )
    split.finish()
    names = ("n", "V0", "V_end", "V_min", "vmax", "max_dVdt", "n_audited", "n_positive",
             "first_violation_s", "max_excess", "rel_rms", "rel_max", "energy_mismatch",
             "converged_at_s")  # fmt: skip
    for name in names:
        assert getattr(split, name) == getattr(one, name), name
    ref = _reference_statistics(series, h, AUDIT_REL_TOL[integrator])
    assert one.n_audited > 1000 and ref["converged_at_s"] is not None  # not vacuous
    for name, value in ref.items():
        if name == "rel_rms":
            assert one.rel_rms == pytest.approx(value, rel=1e-12)
        else:
            assert getattr(one, name) == value, name


def test_monitor_window_grows_if_ready_is_never_called(tmp_path: Path) -> None:
    """A bounded monitor whose rows are never collected (no `ready`) cannot drop them: it
    grows instead of losing states."""
    result = run(load_scenario("pp_hold", ["run.duration=0.1"]), out_dir=tmp_path, keep_series=True)
    setup = result.setup
    mon = EnergyMonitor(
        setup.scene, setup.controller, setup.controller.references, bounded_form(result),
        n_steps=3000, sampled=False, block_steps=50, keep_series=False,
    )  # fmt: skip
    assert len(mon.segment) == 2 * 50 + 16
    for k in range(300):
        mon.observe(setup.data, k)
    assert mon.base == 0 and len(mon.segment) >= 300
    rows = mon.ready()
    assert rows == range(0, 300 - 4)


def test_a_long_still_stretch_spilled_to_a_file_gives_the_same_convergence_time(
    settling: RunResult, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The still stretch's tool positions beyond STILL_IN_MEMORY states go to a temporary
    file; with 100 states in memory (the run is still for ~430 states) the convergence time
    is the in-memory one, and so is every other statistic."""
    from dualarm_sim.monitor import statistics

    series = settling.monitor.series()
    h, integrator = series_h(settling), settling.setup.scenario.model.integrator
    whole = audit_statistics(integrator, h)
    whole.feed(series.fields, series.audited, series.speed, series.p_tool)
    whole.finish()
    monkeypatch.setattr(statistics, "STILL_IN_MEMORY", 100)
    small = audit_statistics(integrator, h)
    for lo in range(0, len(series.t), 37):
        sl = slice(lo, lo + 37)
        fields = {k: v[sl] for k, v in series.fields.items()}
        small.feed(fields, series.audited[sl], series.speed[sl], series.p_tool[sl])
    assert small._spilled >= 300  # the file was used
    small.finish()
    assert small._spill is None  # and closed
    assert whole.converged_at_s is not None
    assert small.converged_at_s == whole.converged_at_s == convergence_time(series)
    assert small.rel_rms == whole.rel_rms and small.n_positive == whole.n_positive


@pytest.mark.parametrize("in_memory", [64, 500, 65536])
def test_convergence_by_position_across_memory_and_file(
    monkeypatch: pytest.MonkeyPatch, in_memory: int
) -> None:
    """Synthetic: the tools last move at state 200, then creep 1e-5 m per step (below the
    speed thresholds, but 1 mm from their final position until state 899): the convergence
    time is where the position criterion says, wherever the far state sits (the file, the
    in-memory buffer), and equals verdict.convergence_time on the whole series."""
    from dualarm_sim.monitor import statistics

    monkeypatch.setattr(statistics, "STILL_IN_MEMORY", in_memory)
    n, h = 1000, 1e-3
    speed = np.zeros((n, 2, 2))
    speed[200] = 1.0
    p = np.zeros((n, 2, 3))
    p[:, :, 0] = 1e-5 * np.arange(n)[:, None]
    fields = {name: np.zeros(n) for name in statistics._FIELDS}
    series = MonitorSeries(
        t=np.arange(n) * h, fields=fields, audited=np.zeros(n, bool), speed=speed, p_tool=p,
        saturated=np.zeros(n, bool),
    )  # fmt: skip
    expected = convergence_time(series)
    assert expected == pytest.approx(0.9, abs=2e-3)  # the far criterion decides (not 0.201)
    stats = audit_statistics("RK4", h)
    for lo in range(0, n, 37):
        sl = slice(lo, lo + 37)
        stats.feed({k: v[sl] for k, v in fields.items()}, series.audited[sl], speed[sl], p[sl])
    stats.finish()
    assert stats.converged_at_s == expected


@pytest.fixture(scope="module")
def sampled_run(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    """A sampled run (500 Hz hold on 0.25 ms steps, P = 8): 1601 states, 200 periods."""
    scenario = load_scenario("sampled_delay", ["run.duration=0.4"])
    return run(scenario, out_dir=tmp_path_factory.mktemp("sampled") / "run", keep_series=True)


def _fed(result: RunResult, block: int):
    """The run's series fed to a fresh accumulator (with evidence) in blocks of ``block``."""
    series = result.monitor.series()
    h, integrator = series_h(result), result.setup.scenario.model.integrator
    stats = audit_statistics(
        integrator, h, n_planned=len(series.t), sampling=sampling_of(result.setup)
    )
    for lo in range(0, len(series.t), block):
        sl = slice(lo, lo + block)
        stats.feed(
            {k: v[sl] for k, v in series.fields.items()}, series.audited[sl],
            series.speed[sl], series.p_tool[sl], series.saturated[sl],
        )  # fmt: skip
    stats.finish()
    assert stats.evidence is not None
    return series, stats, stats.evidence


@pytest.mark.parametrize("block", [1, 7, 500, 10**6])
def test_streamed_evidence_equals_the_whole_array_definitions(
    settling: RunResult, sampled_run: RunResult, block: int
) -> None:
    """EvidenceStream fed in blocks of any length equals evidence.py's whole-array functions
    (the definitions): growth, limit cycle and coverage of a continuous run with a setpoint
    jump, the discrete audit, its growth at the sample instants and coverage of a sampled
    run. Exact, except the growth excess: the round-off floor (a constant) is subtracted
    from the largest rise-beyond-allowance instead of from each, one rounding of ~1e-16 of
    max|V| apart (hence 1e-12 relative to max|V|)."""
    from dualarm_sim.monitor import evidence
    from dualarm_sim.monitor.verdict import (
        GROWTH_REL_TOL,
        LATE_FRACTION,
        LIMIT_CYCLE_DECAY,
        LIMIT_CYCLE_SATURATED,
    )

    # continuous
    series, stats, ev = _fed(settling, block)
    f, h = series.fields, series_h(settling)
    tol_rel = AUDIT_REL_TOL[settling.setup.scenario.model.integrator]
    V, n = f["V"], len(f["V"])
    aud = series.audited & np.isfinite(f["dVdt"])
    scale = np.abs(f["dVdt_predicted"]) + np.abs(f["P_known"]) + np.abs(f["dKdt"])
    window = [np.arange(max(k - 4, 0), min(k + 5, n)) for k in range(n)]
    ws = np.array([np.max(scale[w]) for w in window])
    vloc = np.array([np.max(np.abs(V[w])) for w in window])
    allow = (tol_rel * ws + POS_ABS_TOL_W + ROUNDOFF * vloc / h) * h
    ref_J = np.zeros(n)
    ref_J[1:] = 0.5 * h * (f["P_ref"][1:] + f["P_ref"][:-1])
    booked = (f["P_setpoint"] + f["P_injected"]) * h + ref_J
    assert np.any(f["P_setpoint"] != 0)  # the jump is booked: not vacuous
    want = evidence.energy_growth(
        V, booked, series.t, late=LATE_FRACTION, allow_J=allow, floor_rel=GROWTH_REL_TOL
    )
    got = ev.growth(stats.vmax)
    for name in ("rise_J", "scale_J", "rel", "at_s", "late_rise_J", "late_rel"):
        assert getattr(got, name) == getattr(want, name), name
    assert got.excess_J == pytest.approx(want.excess_J, abs=1e-12 * want.scale_J)
    assert (got.excess_J > 0) == (want.excess_J > 0)
    cycle = evidence.limit_cycle(
        V, series.saturated, late=LATE_FRACTION, min_saturated=LIMIT_CYCLE_SATURATED,
        min_decay=LIMIT_CYCLE_DECAY,
    )  # fmt: skip
    got_cycle = ev.limit_cycle(min_saturated=LIMIT_CYCLE_SATURATED, min_decay=LIMIT_CYCLE_DECAY)
    assert got_cycle == cycle and np.isfinite(cycle.decay)
    assert ev.coverage(None) == evidence.audited_fraction(aud) > 0.9

    # sampled
    series, stats, ev = _fed(sampled_run, block)
    f, h = series.fields, series_h(sampled_run)
    sampling = sampling_of(sampled_run.setup)
    assert sampling is not None
    P = sampling.period_steps
    tol_rel = AUDIT_REL_TOL[sampled_run.setup.scenario.model.integrator]
    want_d = evidence.discrete_audit(
        f["V"], f, period_steps=P, h=h, rel_tol=tol_rel, abs_tol_W=POS_ABS_TOL_W,
        roundoff=ROUNDOFF,
    )  # fmt: skip
    got_d, got_g = ev.discrete(stats.vmax)
    assert got_d.periods == want_d.periods > 100
    for name in ("covered", "dV_J", "tol_J", "excess_J", "dissipated_J", "sampling_J",
                 "residual_J"):  # fmt: skip
        assert np.array_equal(getattr(got_d, name), getattr(want_d, name)), name
    for name in ("residual_rel", "increasing", "first_increase_s", "max_excess_J"):
        assert getattr(got_d, name) == getattr(want_d, name), name
    m = want_d.periods
    ref_J = np.zeros(len(f["V"]))
    ref_J[1:] = 0.5 * h * (f["P_ref"][1:] + f["P_ref"][:-1])
    booked = (f["P_setpoint"] + f["P_injected"]) * h + ref_J
    at = np.arange(m + 1) * P
    per_period = np.concatenate([[0.0], booked[1 : m * P + 1].reshape(m, P).sum(axis=1)])
    want_g = evidence.energy_growth(
        f["V"][at], per_period, series.t[at], late=LATE_FRACTION,
        allow_J=np.concatenate([[0.0], want_d.tol_J]), floor_rel=GROWTH_REL_TOL,
    )  # fmt: skip
    assert got_g == want_g
    aud = series.audited & np.isfinite(f["dVdt"])
    assert ev.coverage(m) == evidence.audited_fraction(aud, want_d.covered)
    assert ev.saturated_steps() == int(np.count_nonzero(series.saturated[1:]))


@pytest.fixture(scope="module")
def transport(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    """pp_transport for 2.5 s (moving from 1 s on), whole history."""
    scenario = load_scenario("pp_transport", ["run.duration=2.5"])
    return run(scenario, out_dir=tmp_path_factory.mktemp("transport") / "run", keep_series=True)


@pytest.mark.parametrize("block", [1, 97, 500, 10**6])
def test_streamed_tracking_equals_the_whole_array_figures(transport: RunResult, block: int) -> None:
    """TrackingRecord fed in blocks of any length gives tracking_figures' numbers on the
    whole arrays (its definition): the extrema and the lag exactly, the rms to 1e-12
    relative (its sums are added in another order than numpy's means)."""
    from dualarm_sim.monitor.tracking import TrackingRecord, tracking_figures

    result = transport
    mon, setup = result.monitor, result.setup
    n = mon.n_observed
    path = setup.controller.references.path
    assert path is not None
    internal = np.sum(mon.F_s[:n, :3] * mon.R[:n, 0, :, 2], axis=1)
    args = (mon.t[:n], mon.p[:n, 0], mon.R[:n, 0])
    want = tracking_figures(path, *args, setup.home.p_1, setup.home.R_1, internal)
    record = TrackingRecord(path, setup.home.p_1, setup.home.R_1, series_h(result))
    for lo in range(0, n, block):
        sl = slice(lo, lo + block)
        record.add(*(a[sl] for a in args), internal[sl])
    got = record.figures()
    assert want["lag_s"] is not None and want["lag_s"] > 0  # the lag search found a delay
    assert set(got) == set(want)
    for key, value in want.items():
        if key.endswith("rms_m"):
            assert got[key] == pytest.approx(value, rel=1e-12), key
        else:
            assert got[key] == value, key


def test_streamed_growth_of_a_growing_run_and_of_one_that_ends_early() -> None:
    """Synthetic V that grows late (an unstable-looking run): the streamed growth, late rise
    and limit cycle equal evidence.py's on the whole arrays; a run that ends before its
    planned length reports no late rise (0) and no swing ratio (NaN), never a made-up one."""
    from dualarm_sim.monitor import evidence
    from dualarm_sim.monitor.evidence_stream import EvidenceStream

    n, h = 1000, 1e-3
    t = np.arange(n) * h
    V = 1.0 + np.where(t > 0.6, (t - 0.6) * 5.0, -t) + 0.01 * np.sin(40 * t)
    booked = np.zeros(n)
    booked[300] = 0.05  # a booked jump: taken off V_net
    allow = np.full(n, 1e-6)
    saturated = t > 0.7

    def stream(upto: int, block: int) -> EvidenceStream:
        ev = EvidenceStream(
            h=h, n_planned=n, late=0.25, floor_rel=1e-6, period_steps=None, rel_tol=1e-3,
            abs_tol_W=1e-9, roundoff=1e-13,
        )  # fmt: skip
        for lo in range(0, upto, block):
            hi = min(lo + block, upto)
            ev.rows(V[lo:hi], np.ones(hi - lo, bool), saturated[lo:hi], {})
            ev.judged(V[lo:hi], booked[lo:hi], allow[lo:hi])
        return ev

    want = evidence.energy_growth(V, booked, t, late=0.25, allow_J=allow, floor_rel=1e-6)
    cycle = evidence.limit_cycle(V, saturated, late=0.25, min_saturated=0.1, min_decay=0.5)
    assert want.late_rel > 0.5 and cycle.found  # not vacuous: both would call it unstable
    for block in (1, 33, n):
        ev = stream(n, block)
        got = ev.growth(float(np.max(np.abs(V))))
        assert (got.rise_J, got.at_s, got.late_rise_J) == (want.rise_J, want.at_s, want.late_rise_J)
        assert got.excess_J == pytest.approx(want.excess_J, abs=1e-12 * want.scale_J)
        assert ev.limit_cycle(min_saturated=0.1, min_decay=0.5) == cycle
    early = stream(700, 50)
    assert early.growth(float(np.max(np.abs(V[:700])))).late_rise_J == 0.0
    short = early.limit_cycle(min_saturated=0.1, min_decay=0.5)
    assert np.isnan(short.decay) and not short.found


def test_streamed_saturation_share_is_exact_at_any_end_and_kept_for_the_last_quarter() -> None:
    """The limit cycle's late saturation share and the saturated-step count equal
    evidence.py's on the whole flags for runs ending at any length (an interrupted run's late
    share is over its actual length), for any block split; the stream keeps only the flags of
    the run's last quarter so far, packed (1 bit per state)."""
    from dualarm_sim.monitor import evidence
    from dualarm_sim.monitor.evidence_stream import EvidenceStream

    rng = np.random.default_rng(7)
    N = 20_000
    saturated = rng.random(N) < np.linspace(0.05, 0.6, N)  # a share that changes along the run
    V = np.ones(N)
    for n_end in (1, 2, 9, 1001, 12_345, N):
        for block in (1, 7, 500, N):
            if block == 1 and n_end > 2000:
                continue  # (one state per call: slow, and the split is covered below)
            ev = EvidenceStream(
                h=1e-3, n_planned=N, late=0.25, floor_rel=1e-6, period_steps=None,
                rel_tol=1e-3, abs_tol_W=1e-9, roundoff=1e-13,
            )  # fmt: skip
            for lo in range(0, n_end, block):
                hi = min(lo + block, n_end)
                ev.rows(V[lo:hi], np.ones(hi - lo, bool), saturated[lo:hi], {})
            want = evidence.limit_cycle(
                V[:n_end], saturated[:n_end], late=0.25, min_saturated=0.1, min_decay=0.5
            )
            got = ev.limit_cycle(min_saturated=0.1, min_decay=0.5)
            assert got.late_saturated == want.late_saturated, (n_end, block)
            assert ev.saturated_steps() == int(np.count_nonzero(saturated[1:n_end]))
            kept = sum(m for _, m, _, _ in ev._saturated)
            assert kept <= 0.25 * n_end + 2 * block, (n_end, block, kept)
