"""report.png's bounded data: the envelope (recording/envelope.py) and the report sink
(recording/report_data.py), live, streamed from an MCAP, and from a killed run's file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dualarm_sim.monitor.energy_monitor import MONITOR_FIELDS
from dualarm_sim.recording.envelope import Envelope
from dualarm_sim.recording.header import Block, RunHeader
from dualarm_sim.recording.mcap_read import read_run
from dualarm_sim.recording.report import draw_report, relative_residual, write_report
from dualarm_sim.recording.report_data import RESIDUAL, ReportData
from dualarm_sim.runner import CONTROL_FIELDS, run
from dualarm_sim.scenario import load_scenario
from dualarm_sim.sinks import make_recorder

CAPACITY = 4096


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[ReportData, Path]:
    """A 2.5-s PP run with a setpoint step (three blocks of the recorder), its live report
    data (4096 buckets: every sample) and its run directory."""
    out = tmp_path_factory.mktemp("report_data") / "run"
    live = ReportData(capacity=CAPACITY, threaded=True)  # as dualarm run feeds it
    run(
        load_scenario("pp_step", ["run.duration=2.5", "targets.steps=[{t=0.1,offset=[0,0,0.01]}]"]),
        out_dir=out,
        sinks=lambda setup, d: make_recorder(setup, d, rerun="off", report=live),
    )
    return live, out


def _series(rec, key: str) -> np.ndarray:
    """The full-resolution series a report key stands for, from a decoded run."""
    name, _, part = key.partition(" ")
    if key == RESIDUAL:
        res = rec.field("/monitor", "residual")
        ok = (rec.field("/monitor", "audited") > 0.5) & np.isfinite(res)
        return np.where(ok, np.abs(res), np.nan)
    topic = "/monitor" if name in dict(MONITOR_FIELDS) else "/control"
    y = rec.field(topic, name)
    if part in ("pos", "rot"):
        return np.linalg.norm(y[:, :3] if part == "pos" else y[:, 3:6], axis=1)
    return y[:, int(part)] if part else y


def test_a_short_run_keeps_every_sample_bit_for_bit(recorded) -> None:
    """Fewer states than buckets: every series the report draws is the recorded series itself,
    live (fed the recorder's blocks), streamed from the MCAP in odd-sized blocks, and from the
    decoded run alike."""
    live, out = recorded
    rec = read_run(out / "run.mcap")
    streamed = ReportData.from_mcap(out / "run.mcap", capacity=CAPACITY, block_rows=377)
    decoded = ReportData.from_run(rec, capacity=CAPACITY)
    assert live.n_steps == streamed.n_steps == rec.n_steps == 2501 and live.envelope.width == 1
    assert live.status == streamed.status == "completed" and not streamed.recovered
    t = rec.t_ns * 1e-9
    assert len(live.keys) > 20
    for data in (live, streamed, decoded):
        for key in data.keys:
            expected = _series(rec, key)
            if key == RESIDUAL:
                t_dots, y_dots = data.residual_dots()
                has = ~np.isnan(expected)
                np.testing.assert_array_equal(t_dots, t[has])
                np.testing.assert_array_equal(y_dots, expected[has])
                continue
            t_line, y_line = data.line(key)
            np.testing.assert_array_equal(t_line, t, err_msg=key)
            np.testing.assert_array_equal(y_line, expected, err_msg=key)
        jumps = t[rec.field("/monitor", "P_setpoint") != 0]
        assert jumps.size >= 1
        np.testing.assert_array_equal(data.setpoint_jumps_s(), jumps)
    # The whole-run scalars agree between the three paths to round-off of the block sums
    # (sums over blocks of different sizes: 1e-12 relative).
    for data in (streamed, decoded):
        assert data.n_audited == live.n_audited
        assert data.audit_reference() == pytest.approx(live.audit_reference(), rel=1e-12)
        np.testing.assert_array_equal(data.finite_min, live.finite_min)
        np.testing.assert_array_equal(data.audited_max, live.audited_max)
        np.testing.assert_array_equal(data.nonzero, live.nonzero)
        np.testing.assert_array_equal(data.exponents, live.exponents)


def test_a_killed_runs_file_streams_to_the_rows_read_run_recovers(recorded, tmp_path) -> None:
    """A file cut inside a chunk (a kill): the stream stops at the last complete record and
    keeps the rows every topic has, as read_run does; the report draws it as INCOMPLETE."""
    _, out = recorded
    whole = (out / "run.mcap").read_bytes()
    cut_rows = []
    for fraction in (0.9, 0.95, 0.98):  # the model attachments fill the first ~80 %
        cut = tmp_path / f"cut_{fraction}.mcap"
        cut.write_bytes(whole[: int(len(whole) * fraction)])
        rec = read_run(cut)
        data = ReportData.from_mcap(cut, capacity=CAPACITY, block_rows=640)
        assert data.recovered and rec.recovered and data.status is None
        assert data.n_steps == rec.n_steps
        cut_rows.append(rec.n_steps)
        for key in ("V", "dVdt", "sensor_force 2", "pose_error_follower rot"):
            np.testing.assert_array_equal(data.line(key)[1], _series(rec, key)[: rec.n_steps])
    assert 0 < max(cut_rows) < 2501  # some cut lands among the rows
    png = write_report(data, tmp_path / "cut.png", summary=None)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_consumer_error_while_streaming_is_raised_not_taken_for_a_killed_run(
    recorded,
) -> None:
    """stream_run reads up to a truncated record and stops there; an error of the consumer
    itself (a bug in the report's data) must surface, not become an INCOMPLETE picture."""
    from dualarm_sim.recording.mcap_read import stream_run

    _, out = recorded

    class Broken:
        def open(self, header: RunHeader) -> None:
            pass

        def write_block(self, block: Block) -> None:
            raise ValueError("the consumer's own bug")

        def close(self, status: str) -> None:
            pass

    with pytest.raises(ValueError, match="the consumer's own bug"):
        stream_run(out / "run.mcap", Broken(), block_rows=640)


def _synthetic(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.integers(1, 5, n)).astype(np.int64) * 1000
    x = rng.standard_normal((n, 3)) * np.array([1.0, 1e-6, 1e3])
    x[rng.random((n, 3)) < 0.05] = np.nan  # gaps
    x[: n // 20, 1] = np.nan  # a whole bucket of NaN only
    x[::97, 2] = 7.0  # ties of a maximum
    ev = rng.random((n, 1)) < 0.002
    return t, x, ev


def test_a_long_series_keeps_each_buckets_true_extremes() -> None:
    """10,007 rows in blocks of random size through 64 buckets (width 256): every bucket's
    min and max (ignoring NaN) equal the true ones of its rows, at the time of their first
    occurrence; first/last, counts and first event times likewise; the line keeps them all."""
    n, capacity = 10_007, 64
    t, x, ev = _synthetic(n, 3)
    env = Envelope(3, n_events=1, capacity=capacity)
    rng = np.random.default_rng(4)
    i = 0
    while i < n:
        k = int(rng.integers(1, 700))
        env.add(t[i : i + k], x[i : i + k], ev[i : i + k])
        i += k
    w = env.width
    assert w == 256 and env.n_buckets == -(-n // w) <= capacity
    a = env._a
    expected_events = []
    for b in range(env.n_buckets):
        rows = slice(b * w, min((b + 1) * w, n))
        xs, ts = x[rows], t[rows]
        assert a["t_first"][b] == ts[0] and a["t_last"][b] == ts[-1]
        np.testing.assert_array_equal(a["first"][b], xs[0])
        np.testing.assert_array_equal(a["last"][b], xs[-1])
        np.testing.assert_array_equal(a["count"][b], np.sum(~np.isnan(xs), axis=0))
        for s in range(3):
            col = xs[:, s]
            if np.all(np.isnan(col)):
                assert np.isnan(a["vmin"][b, s]) and np.isnan(a["vmax"][b, s])
                continue
            assert a["vmin"][b, s] == np.nanmin(col) and a["vmax"][b, s] == np.nanmax(col)
            assert a["tmin"][b, s] == ts[np.nanargmin(col)]
            assert a["tmax"][b, s] == ts[np.nanargmax(col)]
        if ev[rows, 0].any():
            expected_events.append(ts[ev[rows, 0]][0])
    np.testing.assert_array_equal(env.event_times(0), expected_events)
    for s in range(3):
        _, y = env.points(s)
        assert np.nanmax(y) == np.nanmax(x[:, s]) and np.nanmin(y) == np.nanmin(x[:, s])
    assert env.count(2) == np.sum(~np.isnan(x[:, 2]))


def _header() -> RunHeader:
    return RunHeader(
        run_name="synthetic",
        metadata={},
        model_xml="<mujoco/>",
        model_mjb=b"",
        topics={"/monitor": MONITOR_FIELDS, "/control": CONTROL_FIELDS},
        body_names=(),
    )


def _feed(data: ReportData, n_blocks: int, seed: int) -> np.ndarray:
    """Feed random blocks; returns |residual| at the audited states."""
    rng = np.random.default_rng(seed)
    header = _header()
    audited = header.field_slices("/monitor")["audited"].start
    residual = header.field_slices("/monitor")["residual"].start
    res: list[np.ndarray] = []
    for b in range(n_blocks):
        t = (b * 1000 + np.arange(1000)) * 1_000_000
        mon = rng.standard_normal((1000, header.topic_width("/monitor")))
        mon[:, audited] = rng.random(1000) < 0.9
        mon[:, residual] *= 10.0 ** rng.uniform(-14, -3, 1000)
        ctl = rng.standard_normal((1000, header.topic_width("/control")))
        data.write_block(Block(t, {"/monitor": mon, "/control": ctl}, t[:0], np.zeros((0, 0, 7))))
        res.append(np.abs(mon[mon[:, audited] > 0.5, residual]))
    return np.concatenate(res)


def test_the_report_sink_holds_the_same_arrays_for_any_run_length() -> None:
    """Memory bounded in run length: after 2,000 and after 200,000 states the sink holds arrays
    of the same sizes (the envelope's are allocated once), under 5 MB."""

    def sizes(data: ReportData) -> dict[str, int]:
        out = {f"envelope {k}": v.nbytes for k, v in data.envelope._a.items()}
        out |= {k: v.nbytes for k, v in vars(data).items() if isinstance(v, np.ndarray)}
        return out

    short, long = ReportData(), ReportData()
    short.open(_header())
    long.open(_header())
    _feed(short, 2, 0)
    _feed(long, 200, 0)
    assert long.n_steps == 200_000 and long.envelope.width == 128
    assert sizes(short) == sizes(long)
    assert sum(sizes(long).values()) < 5e6


def test_the_off_scale_count_is_exact_on_a_long_run() -> None:
    """The residual panel's "N samples below" note counts exactly (binary-exponent histogram)
    over 200,000 states, though the envelope keeps ~2 dots per bucket."""
    data = ReportData()
    data.open(_header())
    r = _feed(data, 200, 1)
    assert data.n_audited == r.size
    for k in (-60, -40, -33, -20):
        assert data.residuals_below(k) == np.sum(r < 2.0**k)
    fig = draw_report(data, {"verdict": "certified", "audit_tolerance": 1e-3})
    ax = next(a for a in fig.get_axes() if a.get_title(loc="left").startswith("power-balance"))
    note = next(line.get_label() for line in ax.get_lines() if "off scale" in line.get_label())
    _, _, ref = relative_residual(data)
    bottom_W = ax.get_ylim()[0] * ref  # the view's bottom, back in W: a power of two
    k = round(np.log2(bottom_W))
    assert bottom_W == pytest.approx(2.0**k, rel=1e-12)
    assert int(note.split(" ")[0]) == np.sum(r < 2.0**k) > 0
    assert f"({r.size} of 200000)" in ax.get_title(loc="left")


def test_dualarm_run_draws_its_report_without_reading_the_mcap(tmp_path, monkeypatch) -> None:
    """`dualarm run` draws report.png from the sink it fed: reading run.mcap back fails here,
    and the report is written all the same, with the run's step count in its title."""
    import dualarm_sim.recording.report as report_module
    import dualarm_sim.recording.report_data as report_data_module
    from dualarm_sim.cli import main

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("the MCAP was read back")

    monkeypatch.setattr(report_data_module, "stream_run", refuse)
    monkeypatch.setattr("dualarm_sim.recording.mcap_read.read_run", refuse)
    drawn: list[ReportData] = []
    write = report_module.write_report
    monkeypatch.setattr(
        report_module, "write_report", lambda d, *a, **k: (drawn.append(d), write(d, *a, **k))[1]
    )
    out = tmp_path / "run"
    args = ["run", "pp_hold", "--set", "run.duration=0.2", "--out", str(out), "--rerun", "off"]
    assert main([*args, "--quiet"]) == 0
    png = out / "report.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    assert len(drawn) == 1 and drawn[0].n_steps == 201 and drawn[0].status == "completed"


def test_a_long_runs_picture_keeps_every_extreme(recorded) -> None:
    """The 2.5-s run through 64 buckets (width 64, as a ~10-minute run through 2048): the
    drawn lines reach exactly the series' true extremes, the residual dots the true largest
    and smallest audited residual, and the setpoint jump is marked."""
    _, out = recorded
    rec = read_run(out / "run.mcap")
    data = ReportData.from_mcap(out / "run.mcap", capacity=64)
    assert data.envelope.width == 64
    fig = draw_report(data, None)
    axes = {ax.get_title(loc="left")[:12]: ax for ax in fig.get_axes() if ax.get_title(loc="left")}
    V = rec.field("/monitor", "V")
    line = next(
        ln for ln in axes["Lyapunov fun"].get_lines() if ln.get_label().startswith("V - V_end")
    )
    y = line.get_ydata()
    assert len(y) == 4 * data.envelope.n_buckets < rec.n_steps
    assert y.min() == (V - V[-1]).min() and y.max() == (V - V[-1]).max()
    force = rec.field("/control", "sensor_force")[:, 2]
    fz = next(ln for ln in axes["sensed force"].get_lines() if ln.get_label() == "F_s z")
    assert fz.get_ydata().min() == force.min() and fz.get_ydata().max() == force.max()
    dots = next(ln for ln in axes["power-balanc"].get_lines() if ln.get_linestyle() == "None")
    _, res_W = data.residual_dots()
    true = _series(rec, RESIDUAL)
    assert res_W.max() == np.nanmax(true) and res_W.min() == np.nanmin(true)
    np.testing.assert_array_equal(dots.get_ydata(), res_W / data.audit_reference())
    jumps = [ln for ln in axes["Lyapunov fun"].get_lines() if ln.get_label() == "setpoint jump"]
    assert len(jumps) == 1 and jumps[0].get_xdata()[0] == pytest.approx(0.1, abs=2e-3)
