"""Eigen-analysis of ``A``: the modes, their FD uncertainty, and the verdict (package
docstring, "Verdict" and "Modes")."""

from __future__ import annotations

import math
from collections.abc import Sequence

import mujoco
import numpy as np

from dualarm_sim.linearize.results import UNCERTAINTY_FACTOR, VERDICT_TOL, Mode
from dualarm_sim.linearize.state import _dof_names

TOOL_AXES = ("x", "y", "z", "rx", "ry", "rz")
CONTROLLER_STATE = "(controller state)"  # a mode with no joint motion: queue or sensor filter


def _modes(
    A: np.ndarray, A2: np.ndarray, T: float, model: mujoco.MjModel, J_tool: np.ndarray
) -> tuple[np.ndarray, list[Mode]]:
    """Eigen-analysis of A; A2 (the same map at twice the FD step) estimates the FD error."""
    lam, V = np.linalg.eig(A)
    dA = A - A2
    try:
        W = np.linalg.inv(V)  # rows: left eigenvectors, normalised so that W V = I
        first_order = np.abs(np.einsum("ij,jk,ki->i", W, dA, V))
    except np.linalg.LinAlgError:
        first_order = np.full(lam.shape, np.inf)
    lam2 = np.linalg.eigvals(A2)
    nearest = np.array([np.min(np.abs(lam2 - x)) for x in lam])
    uncertainty = np.maximum(first_order, nearest)
    names = _dof_names(model)
    nv = model.nv
    tool_labels = [f"{arm}/{ax}" for arm in ("leader", "follower") for ax in TOOL_AXES]
    modes = []
    for i in np.argsort(-np.abs(lam), kind="stable"):
        val = complex(lam[i])
        if val.imag < -1e-12 * max(abs(val), 1e-300):
            continue  # the conjugate of a listed mode
        mag = abs(val)
        unc = float(uncertainty[i])
        with np.errstate(divide="ignore", invalid="ignore"):
            s = complex(np.log(val) / T) if mag > 0 else complex(-math.inf, 0.0)
        zeta = -s.real / abs(s) if abs(s) > 0 and math.isfinite(s.real) else math.nan
        if s.real == -math.inf:
            zeta = 1.0
        v = V[:, i]
        total = np.linalg.norm(v)
        part = v[:nv] if np.linalg.norm(v[:nv]) > 1e-12 * total else v[nv : 2 * nv]
        norm = np.linalg.norm(part)
        if norm <= 1e-9 * total:  # lives in the controller's memory (queue, sensor filter)
            joints: tuple[tuple[str, float], ...] = ((CONTROLLER_STATE, 1.0),)
            tool: tuple[tuple[str, float], ...] = ((CONTROLLER_STATE, 0.0),)
        else:
            share = np.abs(part) ** 2 / norm**2
            order = np.argsort(-share, kind="stable")
            joints = tuple(
                (names[j], float(share[j]))
                for k, j in enumerate(order)
                if k == 0 or share[j] >= 0.05
            )[:4]
            amp = np.abs(J_tool @ (part / norm))
            tool = tuple(
                (tool_labels[j], float(amp[j])) for j in np.argsort(-amp, kind="stable")[:3]
            )
        tol = _band(unc)
        modes.append(
            Mode(
                eigenvalue=val,
                magnitude=mag,
                uncertainty=unc,
                s=s,
                frequency_hz=abs(s.imag) / (2 * math.pi),
                damping_ratio=float(zeta),
                neutral=abs(mag - 1.0) <= tol,
                joints=joints,
                tool=tool,
            )
        )
    return lam, modes


def _band(uncertainty: float) -> float:
    """Half-width of the marginal band around |lambda| = 1 for one eigenvalue."""
    return max(VERDICT_TOL, UNCERTAINTY_FACTOR * uncertainty)


def _verdict(modes: Sequence[Mode]) -> str:
    if any(m.magnitude > 1.0 + _band(m.uncertainty) for m in modes):
        return "unstable"
    if all(m.magnitude < 1.0 - _band(m.uncertainty) for m in modes):
        return "stable"
    return "marginal"
