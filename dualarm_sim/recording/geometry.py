"""Scene geometry for the viewers, derived from the recorded model (the header's mjb or MJCF).

Every geom of a body listed in `RunHeader.body_names` is placed in that body's frame (the
viewers move the frame with the ``/tf`` poses). Geoms of bodies welded to the world (the world
body, fixed fixtures) are placed in the ``world`` frame at their compiled pose. Geoms of other
moving bodies have no recorded pose and are left out.

Quaternions here are MuJoCo's (w, x, y, z); the sinks convert with `xyzw_from_wxyz`.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from .header import RunHeader

WORLD_FRAME = "world"
"""Frame id of the world (parent of every ``/tf`` transform)."""

_KINDS = {
    int(mujoco.mjtGeom.mjGEOM_PLANE): "plane",
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoid",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
    int(mujoco.mjtGeom.mjGEOM_MESH): "mesh",
}
_INFINITE_PLANE_HALF_SIZE = 5.0  # [m] drawn half-extent of a MuJoCo plane with size 0


def xyzw_from_wxyz(q: np.ndarray) -> np.ndarray:
    """Quaternion(s) from MuJoCo's (w, x, y, z) to (x, y, z, w), shape (..., 4)."""
    q = np.asarray(q, np.float64)
    return q[..., [1, 2, 3, 0]]


def rotate(q_wxyz: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vector `v` (3,) rotated by unit quaternion `q_wxyz` (4,)."""
    out = np.empty(3)
    mujoco.mju_rotVecQuat(out, np.asarray(v, np.float64), np.asarray(q_wxyz, np.float64))
    return out


def load_model(header: RunHeader) -> mujoco.MjModel:
    """The run's compiled model: from the mjb if present, else compiled from the MJCF."""
    if header.model_mjb:
        try:
            return mujoco.MjModel.from_binary_path("model.mjb", {"model.mjb": header.model_mjb})
        except Exception:  # e.g. an mjb written by another MuJoCo version: use the MJCF
            pass
    return mujoco.MjModel.from_xml_string(header.model_xml)


@dataclass(frozen=True)
class GeomShape:
    """One drawable geom, posed in a frame that the viewers know.

    Attributes:
        name: geom name, or ``geom<id>`` if unnamed.
        frame: body name (a ``/tf`` child frame) or `WORLD_FRAME`.
        kind: ``box``, ``sphere``, ``capsule``, ``cylinder``, ``ellipsoid``, ``plane``, ``mesh``.
        size: shape (3,), MuJoCo ``geom_size`` [m]: half-sizes (box, ellipsoid, plane), radius
            and half-length (capsule, cylinder), radius (sphere).
        pos: shape (3,), geom origin in `frame` [m].
        quat: shape (4,), geom orientation in `frame`, (w, x, y, z).
        rgba: shape (4,), colour in [0, 1].
        vertices: mesh only: shape (nv, 3) vertices in the geom frame [m].
        faces: mesh only: shape (nf, 3) int32 vertex indices.
    """

    name: str
    frame: str
    kind: str
    size: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    rgba: np.ndarray
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None

    def drawn_plane_half_sizes(self) -> np.ndarray:
        """Plane only: (hx, hy) half-extents to draw [m] (MuJoCo size 0 means infinite)."""
        return np.where(self.size[:2] > 0, self.size[:2], _INFINITE_PLANE_HALF_SIZE)


def scene_geoms(model: mujoco.MjModel, body_names: tuple[str, ...]) -> list[GeomShape]:
    """Drawable geoms of `model` (see the module docstring for which ones and in which frame)."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)  # world poses at qpos0 for world-fixed geoms
    posed = set(body_names)
    shapes: list[GeomShape] = []
    for g in range(model.ngeom):
        kind = _KINDS.get(int(model.geom_type[g]))
        if kind is None:
            continue  # hfield, sdf, flex: not drawn
        rgba = model.geom_rgba[g].copy()
        if model.geom_matid[g] >= 0:
            rgba = model.mat_rgba[model.geom_matid[g]].copy()
        if rgba[3] <= 0.0:
            continue
        body = int(model.geom_bodyid[g])
        body_name = model.body(body).name
        if body_name in posed:
            frame, pos, quat = body_name, model.geom_pos[g].copy(), model.geom_quat[g].copy()
        elif int(model.body_weldid[body]) == 0:
            quat = np.empty(4)
            mujoco.mju_mat2Quat(quat, data.geom_xmat[g])
            frame, pos = WORLD_FRAME, data.geom_xpos[g].copy()
        else:
            continue
        vertices = faces = None
        if kind == "mesh":
            mesh = int(model.geom_dataid[g])
            v0, nv = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
            f0, nf = model.mesh_faceadr[mesh], model.mesh_facenum[mesh]
            vertices = model.mesh_vert[v0 : v0 + nv].astype(np.float64)
            faces = model.mesh_face[f0 : f0 + nf].astype(np.int32)
        shapes.append(
            GeomShape(
                name=model.geom(g).name or f"geom{g}",
                frame=frame,
                kind=kind,
                size=model.geom_size[g].copy(),
                pos=pos,
                quat=quat,
                rgba=rgba,
                vertices=vertices,
                faces=faces,
            )
        )
    return shapes
