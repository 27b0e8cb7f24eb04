"""The pieces of evidence the verdict and the stability answer rest on, each from arrays.

Every function here takes monitor series (numpy arrays, one row per observed state k, t_k =
k h) and returns a small frozen record, so each can be tested alone and later fed from bounded
windows. The thresholds, and why, are in `monitor/verdict.py`'s docstring.

* `audited_fraction`: the share of the run's states whose power balance entered an audit.
* `energy_growth`: the largest rise of V net of booked injected energy (THEORY section 4: with
  the certificate's preconditions V never rises; setpoint jumps and the testing injection are
  energy put in on purpose and booked, so they are taken off first).
* `discrete_audit`: the per-control-period certificate of sampled mode (THEORY section 8).
* `limit_cycle`: sustained saturation with a non-decaying V at the end of the run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def audited_fraction(audited: np.ndarray, covered: np.ndarray | None = None) -> float:
    """Share of the run's states whose power balance entered the audit, in [0, 1].

    ``audited``: (n,) bool, the state's stencil audit (continuous power balance) counted.
    ``covered``: (n,) bool or None, the state lies inside a control period that the
    per-period (discrete) audit checked; a state counts when either holds. 0 for an empty run.
    """
    if audited.size == 0:
        return 0.0
    hit = audited if covered is None else (audited | covered)
    return float(np.mean(hit))


@dataclass(frozen=True)
class Growth:
    """Largest rise of V_net = V - (booked injected energy so far) over the run.

    rise_J: max over k of V_net[k] - min_{j <= k} V_net[j] [J] (0 when V_net never rises).
    scale_J: max |V| over the run [J]: the energy the rise is judged against.
    rel: rise_J / scale_J. at_s: time of the rise's top [s] (None when there is none).
    late_rise_J: max V_net over the run's last ``late`` share - min V_net before it [J]
    (>= 0): a rise that is still there at the end, not a transient that decayed.
    late_rel: late_rise_J / scale_J.
    excess_J: the largest rise beyond its allowance (``energy_growth``), > 0 = V grew beyond
    tolerance; excess_at_s: where (None when excess_J <= 0).
    """

    rise_J: float
    scale_J: float
    rel: float
    at_s: float | None
    late_rise_J: float
    late_rel: float
    excess_J: float = 0.0
    excess_at_s: float | None = None


def energy_growth(
    V: np.ndarray,
    booked_J: np.ndarray,
    t: np.ndarray,
    *,
    late: float = 0.25,
    allow_J: np.ndarray | None = None,
    floor_rel: float = 0.0,
) -> Growth:
    """The largest rise of V net of booked energy, the part of it that lasts, and how far a
    rise exceeds what integration error allows (`Growth`).

    ``V``: (n,) [J]; ``booked_J``: (n,) energy deliberately put in during the step that ends
    at state k [J] (setpoint jumps, testing injection), so V_net = V - cumsum(booked_J);
    ``t``: (n,) [s]; ``late``: the share of the run that counts as its end. A rise from the
    running minimum at j to k is allowed the sum of ``allow_J`` (n,) [J] over j..k (the
    audit's own per-step dV/dt tolerance times h) + ``floor_rel`` * max|V| (round-off).
    """
    if V.size == 0:
        return Growth(0.0, 0.0, 0.0, None, 0.0, 0.0)
    V_net = V - np.cumsum(booked_J)
    running_min = np.minimum.accumulate(V_net)
    rises = V_net - running_min
    k = int(np.argmax(rises))
    rise = float(rises[k])
    scale = float(np.max(np.abs(V)))
    late_rise = 0.0
    if V.size >= 2:
        k_late = min(max(1, int(V.size * (1 - late))), V.size - 1)
        late_rise = max(float(np.max(V_net[k_late:]) - np.min(V_net[:k_late])), 0.0)
    rel = rise / scale if scale > 0 else 0.0
    late_rel = late_rise / scale if scale > 0 else 0.0
    idx = np.arange(V.size)
    at_min = np.maximum.accumulate(np.where(V_net == running_min, idx, 0))
    G = np.cumsum(allow_J) if allow_J is not None else np.zeros(V.size)
    excess = rises - (G - G[at_min] + floor_rel * scale)
    ke = int(np.argmax(excess))
    worst = float(excess[ke])
    return Growth(
        rise, scale, rel, float(t[k]) if rise > 0 else None, late_rise, late_rel,
        worst, float(t[ke]) if worst > 0 else None,
    )  # fmt: skip


@dataclass(frozen=True)
class DiscreteAudit:
    """The per-period audit of a sampled run (THEORY section 8), over every full period.

    periods: control periods audited. covered: (n,) bool, the state lies in one of them.
    dV_J: (periods,) V(t_{j+1}) - V(t_j) at the sample instants t_j = j P h [J].
    tol_J: (periods,) the tolerance each dV_J is held to [J]. excess_J: dV_J - tol_J.
    dissipated_J: (periods,) energy the damping terms took out over the period (>= 0) [J].
    sampling_J: (periods,) booked zero-order-hold energy (P_sampling) over the period [J].
    residual_J: (periods,) dV_J - the booked energy balance over the period [J].
    residual_rel: sum |residual_J| / sum (gross energy flow per period) (nan if no period).
    increasing: number of periods with excess_J > 0; first_increase_s: start of the first
    (None if none); max_excess_J: the largest excess (0 if none).
    """

    periods: int
    covered: np.ndarray
    dV_J: np.ndarray
    tol_J: np.ndarray
    excess_J: np.ndarray
    dissipated_J: np.ndarray
    sampling_J: np.ndarray
    residual_J: np.ndarray
    residual_rel: float
    increasing: int
    first_increase_s: float | None
    max_excess_J: float


def discrete_audit(
    V: np.ndarray,
    powers: dict[str, np.ndarray],
    *,
    period_steps: int,
    h: float,
    rel_tol: float,
    abs_tol_W: float,
    roundoff: float,
) -> DiscreteAudit:
    """Audit V at the sample instants of a sampled run (THEORY section 8).

    ``V``: (n,) [J] at states k = 0..n-1. ``powers``: (n,) arrays [W] of the monitor:
    ``dVdt_predicted``, ``P_known``, ``P_sampling``, ``P_joint_damping``,
    ``P_follower_damping``, ``P_setpoint`` and ``dKdt``; each row k is the value at state k
    with the torque held during step k - 1, so the energy of step k - 1 is the right-endpoint
    sum ``P[k] h`` (first order in h; exact would need the held torque at both ends of each
    step). ``period_steps``: P. The period's tolerance: ``rel_tol`` * its gross energy flow
    (|predicted| + |known| + |dK/dt|, summed like the powers) + ``abs_tol_W`` * P h +
    ``roundoff`` * max|V| (V is evaluated to round-off, not integrated).
    """
    n = V.size
    P = int(period_steps)
    m = (n - 1) // P if n > 0 else 0
    covered = np.zeros(n, dtype=bool)
    covered[: m * P + 1 if m else 0] = True
    idx = np.arange(m + 1) * P
    dV = V[idx[1:]] - V[idx[:-1]]

    def per_period(x: np.ndarray) -> np.ndarray:
        if m == 0:
            return np.zeros(0)
        return x[1 : m * P + 1].reshape(m, P).sum(axis=1) * h

    booked = per_period(powers["dVdt_predicted"] + powers["P_known"] + powers["P_setpoint"])
    gross = per_period(
        np.abs(powers["dVdt_predicted"]) + np.abs(powers["P_known"]) + np.abs(powers["dKdt"])
    )
    dissipated = -per_period(
        powers["dVdt_predicted"] + powers["P_joint_damping"] + powers["P_follower_damping"]
    )
    sampling = per_period(powers["P_sampling"])
    vmax = float(np.max(np.abs(V))) if n else 0.0
    # Setpoint jumps and the reference port's work (moving targets, THEORY section 7) are
    # booked energy, not a rise of V: take them off the period's change.
    P_ref = powers.get("P_ref")
    jumps = per_period(powers["P_setpoint"] + (0.0 if P_ref is None else P_ref))
    tol = rel_tol * gross + abs_tol_W * P * h + roundoff * vmax
    excess = (dV - jumps) - tol
    residual = dV - booked
    total = float(np.sum(gross))
    residual_rel = float(np.sum(np.abs(residual))) / total if m and total > 0 else float("nan")
    inc = excess > 0
    return DiscreteAudit(
        periods=m,
        covered=covered,
        dV_J=dV,
        tol_J=tol,
        excess_J=excess,
        dissipated_J=dissipated,
        sampling_J=sampling,
        residual_J=residual,
        residual_rel=residual_rel,
        increasing=int(np.count_nonzero(inc)),
        first_increase_s=float(idx[np.argmax(inc)] * h) if inc.any() else None,
        max_excess_J=float(np.max(excess[inc])) if inc.any() else 0.0,
    )


@dataclass(frozen=True)
class LimitCycle:
    """Sustained saturation with a non-decaying V at the end of the run.

    late_saturated: fraction of the last ``late`` share of the states with a clamped joint.
    decay: max V - min V over the last eighth of the run / the same over the eighth before
    (1 for a steady oscillation, << 1 for a decaying one; nan when the run is too short).
    found: late_saturated >= the threshold and decay >= its threshold.
    """

    late_saturated: float
    decay: float
    found: bool


def limit_cycle(
    V: np.ndarray,
    saturated: np.ndarray,
    *,
    late: float,
    min_saturated: float,
    min_decay: float,
) -> LimitCycle:
    """Whether the run ends in an oscillation held by the torque limits (`LimitCycle`).

    ``V``: (n,) [J]; ``saturated``: (n,) bool. ``late``: share of the run that counts as its
    end; ``min_saturated``, ``min_decay``: the thresholds of `LimitCycle.found`.
    """
    n = V.size
    tail = saturated[max(1, int(n * (1 - late))) :]
    frac = float(np.mean(tail)) if tail.size else 0.0
    e = n // 8
    if e < 2:
        return LimitCycle(frac, float("nan"), False)
    last, before = V[n - e :], V[n - 2 * e : n - e]
    swing_before = float(np.ptp(before))
    decay = float(np.ptp(last)) / swing_before if swing_before > 0 else 0.0
    return LimitCycle(frac, decay, frac >= min_saturated and decay >= min_decay)
