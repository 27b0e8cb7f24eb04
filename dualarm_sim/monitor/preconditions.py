"""The preconditions of the certificate THEORY states for a run, each checked, not assumed.

THEORY section 4 proves dV/dt = -xd^T Kv xd (PP, paper (4.46)) or -xd1^T Kv xd1 (PF, (4.59))
for the paper's law under conditions the paper leaves implicit; section 8 adds those of the
discrete-time certificate of sampled mode. Each is listed here with what the run had, so that
a verdict never rests on one that failed (`monitor/verdict.py`: with any unmet, at best
``consistent``).

* ``gravity_compensation_exact`` (both): the gravity model uses the true load mass
  (``controller.load_mass_estimate`` unset or equal to ``model.load_mass``); otherwise an
  unmodelled gravity power enters dV/dt (THEORY section 3).
* ``V_positive_definite`` (both): V's potential has a strict minimum at the equilibrium
  (Hessian check of `verdict.potential_hessian`); a non-increasing V certifies nothing
  otherwise (THEORY section 4; PF under compression buckles).
* ``no_saturation`` (both): no joint torque was clamped; the clamp's power is booked, but the
  paper's law is not what ran while it acted.
* ``no_power_injection`` (both): the testing option ``joint_power_injection`` is 0.
* ``kf_isotropic`` (PF): one scalar force gain for all six wrench components (to
  KF_ISOTROPIC_RTOL = 1e-12 relative, round-off of the mean the torque gains take); Lambda_2
  couples the axes, and the weight 1/(1+kf) of V needs a scalar (THEORY section 4).
* ``memoryless_controller`` (sampled): no output delay and no sensor filter or delay, so the
  sampled loop's state at a sample instant is the arms' state alone and V is a function of
  the whole state of the discrete-time system (THEORY section 8); with memory, the queue and
  the filter hold energy V does not count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KF_ISOTROPIC_RTOL = 1e-12


@dataclass(frozen=True)
class Sampling:
    """How a sampled run's controller executes: P physics steps per control period, output
    delay D physics steps, and whether a sensor filter or sensor delay holds state."""

    period_steps: int
    delay_steps: int
    sensor_memory: bool


@dataclass(frozen=True)
class Precondition:
    """One precondition: its name, whether the run met it, and what was seen (one line)."""

    name: str
    met: bool
    detail: str

    def as_dict(self) -> dict[str, str | bool]:
        return {"name": self.name, "met": self.met, "detail": self.detail}


def preconditions(
    *,
    strategy: str,
    kf: np.ndarray,
    load_mass: float,
    load_mass_estimate: float | None,
    V_positive_definite: bool | None,
    saturated_steps: int,
    joint_power_injection: float,
    sampling: Sampling | None,
) -> tuple[Precondition, ...]:
    """The preconditions THEORY states for this run's certificate, each met or unmet.

    ``kf``: (6,) the follower's force gains [-] (PF; ignored for PP). ``load_mass`` and
    ``load_mass_estimate`` [kg] (None = exact). ``V_positive_definite``: the Hessian check's
    answer, None when it could not be made (diverged, no equilibrium found): unmet.
    ``saturated_steps``: steps with a clamped joint. ``joint_power_injection`` [N m s/rad].
    ``sampling``: None in continuous mode.
    """
    out = []
    exact = load_mass_estimate is None or load_mass_estimate == load_mass
    out.append(
        Precondition(
            "gravity_compensation_exact",
            exact,
            "gravity model uses the true load mass"
            if exact
            else f"load_mass_estimate {load_mass_estimate:g} kg != load_mass {load_mass:g} kg",
        )
    )
    if V_positive_definite is None:
        pd = Precondition("V_positive_definite", False, "not checked: no equilibrium found")
    else:
        pd = Precondition(
            "V_positive_definite",
            V_positive_definite,
            "Hessian of V's potential positive definite at the equilibrium"
            if V_positive_definite
            else "Hessian of V's potential not positive definite at the equilibrium",
        )
    out.append(pd)
    out.append(
        Precondition(
            "no_saturation",
            saturated_steps == 0,
            f"{saturated_steps} steps with a joint torque clamped at its limit",
        )
    )
    out.append(
        Precondition(
            "no_power_injection",
            joint_power_injection == 0.0,
            f"testing.joint_power_injection = {joint_power_injection:g} N m s/rad",
        )
    )
    if strategy == "pf":
        kf = np.asarray(kf, dtype=float)
        # 1e-12 relative: the torque components get the mean of the three force gains
        # (build.py), which differs from an exactly scalar kf by an ulp of round-off.
        iso = bool(np.max(np.abs(kf - kf[0])) <= KF_ISOTROPIC_RTOL * abs(kf[0]))
        out.append(
            Precondition(
                "kf_isotropic",
                iso,
                f"kf = {kf[0]:g} on all six wrench components"
                if iso
                else "kf differs between wrench components: " + ", ".join(f"{v:g}" for v in kf),
            )
        )
    if sampling is not None:
        memoryless = sampling.delay_steps == 0 and not sampling.sensor_memory
        what = []
        if sampling.delay_steps:
            what.append(f"output delay {sampling.delay_steps} steps")
        if sampling.sensor_memory:
            what.append("sensor filter/delay")
        out.append(
            Precondition(
                "memoryless_controller",
                memoryless,
                "no output delay, no sensor filter or delay"
                if memoryless
                else ", ".join(what) + ": the controller holds state V does not count",
            )
        )
    return tuple(out)
