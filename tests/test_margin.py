"""`dualarm margin`: the stability boundary along one parameter (linearize/margin.py).

Kept lean: coarse scans (2-3 points), a 1 % bisection tolerance, short confirming runs. The
known boundaries: PP, Euler at 1 ms, pp_hold's kick, kr = 2e4 N m/rad: ks = 3.86e6 N/m (the
README's 3.88e6 is for kr = ks/200), a 500 Hz flip mode; sampled 1 kHz RK4 at 1 ms: the
output delay boundary lies between 11 and 12 ms (rho 0.99996 / 1.004 per period).
"""

from __future__ import annotations

import json

import pytest

from dualarm_sim import cli
from dualarm_sim.linearize.margin import margin

EULER_STIFF = ["model.integrator=Euler", "model.kr=2e4"]


def test_pp_euler_stiff_sensor_boundary() -> None:
    r = margin(
        "pp_hold", "model.ks", overrides=EULER_STIFF, value_range=(3e6, 5e6), rtol=1e-2,
        points=3, confirm_duration=0.3,
    )  # fmt: skip
    assert r.found and r.bracket is not None and r.boundary is not None
    lo, hi = r.bracket
    assert lo <= r.boundary <= hi
    assert (hi - lo) <= 1e-2 * hi  # the stated tolerance
    assert 3.80e6 < r.boundary < 3.95e6, r.boundary  # measured 3.862e6 (module docstring)
    assert r.stable_side == "below"
    assert r.bracket_rho is not None and r.bracket_rho[0] < 1.0 < r.bracket_rho[1]
    mode = r.critical_mode
    assert mode is not None and mode.frequency_hz == pytest.approx(500.0, rel=1e-6)  # Nyquist
    inside, outside = r.confirmations
    assert inside.value < lo and outside.value > hi
    assert not inside.lost and inside.status == "completed"
    assert outside.lost and outside.status == "diverged"
    assert r.agrees is True


def test_sampled_delay_boundary_on_the_grid() -> None:
    """delay_ms lives on multiples of the 1 ms timestep: the bracket ends are neighbours, and
    the confirming runs (1 s) at them settle and saturate in a limit cycle respectively."""
    r = margin(
        "pp_hold", "controller.delay_ms", overrides=["controller.mode=sampled"],
        value_range=(10.0, 12.0), points=2, confirm_duration=1.0,
    )  # fmt: skip
    assert r.found and r.bracket == pytest.approx((11.0, 12.0))
    assert r.boundary is not None and 11.0 <= r.boundary <= 12.0
    assert r.tolerance.startswith("grid")
    assert r.bracket_rho is not None and r.bracket_rho[0] < 1.0 < r.bracket_rho[1]
    inside, outside = r.confirmations
    assert (inside.value, outside.value) == (11.0, 12.0)
    assert not inside.lost and outside.lost
    assert outside.stability == "unstable"
    assert r.agrees is True


def test_no_crossing_exits_3_and_writes_json(tmp_path, capsys) -> None:
    out = tmp_path / "m.json"
    code = cli.main(
        ["margin", "pp_hold", "--param", "model.ks", "--range", "1e4:1e5", "--points", "2",
         "--set", "model.integrator=Euler", "--no-simulate", "--json", str(out)]
    )  # fmt: skip
    assert code == 3
    assert "no crossing" in capsys.readouterr().out
    payload = json.loads(out.read_text())
    assert payload["found"] is False and payload["boundary"] is None
    assert [p["verdict"] for p in payload["scan"]] == ["stable", "stable"]
    assert payload["mujoco_version"]


def test_plot_draws_rho_against_the_parameter(tmp_path, capsys) -> None:
    """--plot writes the picture (rho against the parameter, sweep.maps.plot_margin, whose
    structure tests/test_sweep.py checks) from the scan; a --plot under a file is refused
    before the search (exit 2, nothing written)."""
    png = tmp_path / "plots" / "margin.png"
    args = ["margin", "pp_hold", "--param", "model.ks", "--range", "1e4:1e5", "--points", "2",
            "--set", "model.integrator=Euler", "--no-simulate"]  # fmt: skip
    assert cli.main([*args, "--plot", str(png)]) == 3
    assert (
        png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"wrote {png}" in capsys.readouterr().out
    )
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert cli.main([*args, "--plot", str(blocker / "m.png")]) == 2
    assert "--plot" in capsys.readouterr().err and not (blocker.parent / "m.png").exists()


@pytest.mark.parametrize(
    "args, field",
    [
        (["--param", "model.nope"], "--param"),
        (["--param", "controller.strategy"], "--param"),
        (["--param", "model.ks", "--range", "5:1"], "--range"),
        (["--param", "model.ks", "--range", "abc"], "--range"),
    ],
)
def test_bad_input_exits_2(capsys, args, field) -> None:
    code = cli.main(["margin", "pp_hold", *args, "--no-simulate"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("dualarm: error: ") and field in err and err.count("\n") == 1


def test_sampled_rate_boundary_with_implicitfast() -> None:
    """rate_hz lives on 1/(n timestep): at 1 ms, 50 Hz (20 steps per period) is unstable
    (a 25 Hz mode at the Nyquist frequency, rho 1.047 per period) and 52.6 Hz (19 steps)
    stable, with implicitfast as with RK4 (README: 50 Hz grows at +1.67 /s)."""
    r = margin(
        "pp_hold", "controller.rate_hz",
        overrides=["controller.mode=sampled", "model.integrator=implicitfast"],
        value_range=(45.0, 60.0), points=2, confirm=False,
    )  # fmt: skip
    assert r.found and r.bracket == pytest.approx((50.0, 1000.0 / 19))
    assert r.stable_side == "above"
    assert r.bracket_rho is not None and r.bracket_rho[0] > 1.0 > r.bracket_rho[1]
    assert r.critical_mode is not None
    assert r.critical_mode.frequency_hz == pytest.approx(25.0, rel=1e-6)
    assert r.confirmations == () and r.agrees is None
