"""An environment's bodies as Rerun 3D primitives, posed from the simulator's state.

No rendering and no OpenGL: the shapes come from the model (MuJoCo's geoms, or a rod for
Pendulum-v1) and the poses from the simulator's state, so a recording works on a
headless machine.

A scene has a fixed list of bodies. Each body is one entity whose pose (translation and
quaternion, in the episode's world frame) changes every step; its shapes are static
children posed in the body's frame. Per step a scene only copies the raw state it needs
(:meth:`Scene.snapshot`, a few microseconds); poses are computed for a whole episode at
once (:meth:`Scene.poses`).

- MuJoCo (``env.unwrapped`` has ``.model`` and ``.data``): one body per MuJoCo body that
  carries a visible geom, posed from ``data.xpos`` / ``data.xquat``; each geom is a static
  child at ``model.geom_pos`` / ``geom_quat``. box → Boxes3D, sphere and ellipsoid →
  Ellipsoids3D, capsule → Capsules3D, cylinder → Cylinders3D, mesh / height field / SDF →
  their bounding box. Planes are left out: the 3D view's line grid stands for the floor
  (a 40 m plane would also make the viewer's camera frame the floor, not the robot).
- Pendulum-v1: one body ``pole`` hinged at a pivot 1.2 m above the origin (so that it
  hangs above the view's floor grid), turning in the x–z plane with the angle
  ``env.unwrapped.state[0]`` (0 = upright), and the static ``pivot``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import rerun as rr

# MuJoCo paints a geom with its material's colour only when the geom keeps the default
# rgba; a geom with its own rgba keeps it even with a material.
_MUJOCO_DEFAULT_RGBA = np.array([0.5, 0.5, 0.5, 1.0], dtype=np.float32)
# MuJoCo draws geom groups 0-2 by default; higher groups are collision or debug shapes.
_MUJOCO_VISIBLE_GROUPS = 3
_SAFE_NAME = re.compile(r"[^A-Za-z0-9_.-]")


class Scene(Protocol):
    """The bodies of one environment: static shapes plus per-step poses."""

    body_names: list[str]
    root_body: str | None  # the body that carries the others (a camera follows it), if any

    def log_shapes(self, rec: rr.RecordingStream, bodies_path: str) -> None:
        """Log every body's shapes, static, under ``bodies_path/<body>/...``."""

    def snapshot(self, env: Any) -> np.ndarray:
        """A copy of the part of ``env``'s current state that the poses come from."""

    def poses(self, snapshots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Poses from stacked snapshots ``(T, ...)``: translations ``(T, B, 3)``, quaternions xyzw ``(T, B, 4)``."""

    def bounds(self, env: Any) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned box ``(lo, hi)``, each ``(3,)``, around the shapes in ``env`` now (world frame)."""


def scene_for(env: Any) -> Scene | None:
    """The scene of ``env`` (a gymnasium env, wrapped or not), or None when it has no known bodies."""
    base = getattr(env, "unwrapped", env)
    if hasattr(base, "model") and hasattr(base, "data"):
        return MujocoScene(base.model)
    if type(base).__name__ == "PendulumEnv" and hasattr(base, "state"):
        return PendulumScene()
    return None


def _entity_name(name: str, fallback: str) -> str:
    """A MuJoCo name as one entity path part (MuJoCo allows empty and odd names)."""
    return _SAFE_NAME.sub("_", name) if name else fallback


@dataclass
class _Geom:
    index: int
    name: str


class MujocoScene:
    """A MuJoCo model's visible geoms, grouped by the body that carries them."""

    def __init__(self, model: Any):
        import mujoco

        self.model = model
        self._mujoco = mujoco
        geoms_by_body: dict[int, list[_Geom]] = {}
        for g in range(model.ngeom):
            if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE:
                continue
            if model.geom_group[g] >= _MUJOCO_VISIBLE_GROUPS or self._rgba(g)[3] == 0:
                continue
            geoms_by_body.setdefault(int(model.geom_bodyid[g]), []).append(
                _Geom(g, _entity_name(model.geom(g).name, f"geom_{g}"))
            )
        self.body_ids = np.array(sorted(geoms_by_body), dtype=np.int64)
        self.body_names = [_entity_name(model.body(b).name, f"body_{b}") for b in self.body_ids]
        self._geoms = [geoms_by_body[b] for b in self.body_ids]
        # The first moving body hung directly from the world: Hopper's torso, the cart.
        roots = [n for b, n in zip(self.body_ids, self.body_names, strict=True) if b and model.body_parentid[b] == 0]
        self.root_body = roots[0] if roots else None
        self._visible_geoms = np.array([g.index for gs in self._geoms for g in gs], dtype=np.int64)

    def _rgba(self, g: int) -> np.ndarray:
        rgba = self.model.geom_rgba[g]
        mat = self.model.geom_matid[g]
        if mat >= 0 and np.allclose(rgba, _MUJOCO_DEFAULT_RGBA):
            rgba = self.model.mat_rgba[mat]
        return np.asarray(rgba, dtype=np.float32)

    def _shape(self, g: int) -> rr.AsComponents:
        """Geom ``g`` as a primitive in its own frame (MuJoCo's capsule/cylinder axis is local z)."""
        kinds = self._mujoco.mjtGeom
        kind, size = self.model.geom_type[g], self.model.geom_size[g]
        color = np.round(self._rgba(g) * 255).astype(np.uint8)
        if kind == kinds.mjGEOM_BOX:
            return rr.Boxes3D(half_sizes=[size], colors=[color], fill_mode="solid")
        if kind == kinds.mjGEOM_SPHERE:
            return rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], colors=[color], fill_mode="solid")
        if kind == kinds.mjGEOM_ELLIPSOID:
            return rr.Ellipsoids3D(half_sizes=[size], colors=[color], fill_mode="solid")
        if kind == kinds.mjGEOM_CAPSULE:
            # Rerun's capsule runs from its origin along +z; MuJoCo's is centred.
            radius, half_length = size[0], size[1]
            return rr.Capsules3D(
                lengths=[2 * half_length],
                radii=[radius],
                translations=[[0, 0, -half_length]],
                colors=[color],
                fill_mode="solid",
            )
        if kind == kinds.mjGEOM_CYLINDER:
            return rr.Cylinders3D(lengths=[2 * size[1]], radii=[size[0]], colors=[color], fill_mode="solid")
        # Meshes, height fields and SDFs: MuJoCo's local bounding box (centre, half sizes).
        aabb = self.model.geom_aabb[g]
        return rr.Boxes3D(centers=[aabb[:3]], half_sizes=[aabb[3:]], colors=[color], fill_mode="solid")

    def log_shapes(self, rec: rr.RecordingStream, bodies_path: str) -> None:
        for body, geoms in zip(self.body_names, self._geoms, strict=True):
            for geom in geoms:
                path = f"{bodies_path}/{body}/{geom.name}"
                quat_wxyz = self.model.geom_quat[geom.index]
                rec.log(
                    path,
                    rr.Transform3D(
                        translation=self.model.geom_pos[geom.index],
                        quaternion=rr.Quaternion(xyzw=np.roll(quat_wxyz, -1)),
                    ),
                    self._shape(geom.index),
                    static=True,
                )

    def snapshot(self, env: Any) -> np.ndarray:
        data = env.unwrapped.data
        return np.concatenate([data.xpos, data.xquat], axis=1)  # (nbody, 3 + 4), quaternions wxyz

    def poses(self, snapshots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        bodies = snapshots[:, self.body_ids].astype(np.float32)
        return bodies[..., :3], bodies[..., [4, 5, 6, 3]]

    def bounds(self, env: Any) -> tuple[np.ndarray, np.ndarray]:
        # Bounding spheres: loose, but only used to frame the camera and space episodes.
        centres = env.unwrapped.data.geom_xpos[self._visible_geoms]
        radii = self.model.geom_rbound[self._visible_geoms][:, None]
        if not len(centres):
            return np.zeros(3), np.zeros(3)
        return (centres - radii).min(axis=0), (centres + radii).max(axis=0)


class PendulumScene:
    """Gymnasium's Pendulum-v1: a unit rod hinged at a pivot, turning in the x–z plane."""

    ROD_LENGTH = 1.0
    ROD_RADIUS = 0.05
    PIVOT = np.array([0.0, 0.0, 1.2])

    def __init__(self) -> None:
        self.body_names = ["pole"]
        self.root_body = None  # the pole only turns: a fixed camera is best

    def log_shapes(self, rec: rr.RecordingStream, bodies_path: str) -> None:
        rod = rr.Capsules3D(
            lengths=[self.ROD_LENGTH], radii=[self.ROD_RADIUS], colors=[[204, 77, 77]], fill_mode="solid"
        )
        rec.log(f"{bodies_path}/pole/rod", rod, static=True)
        rec.log(
            f"{bodies_path}/pivot",
            rr.Ellipsoids3D(half_sizes=[[0.06] * 3], centers=[self.PIVOT], colors=[[40, 40, 40]], fill_mode="solid"),
            static=True,
        )

    def snapshot(self, env: Any) -> np.ndarray:
        return np.array(env.unwrapped.state[:1], dtype=np.float64)  # the angle θ

    def poses(self, snapshots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # Gymnasium draws the rod at (-sin θ, cos θ): θ = 0 is upright. Turning the rod's
        # +z axis that way is a rotation by -θ about y.
        half = -snapshots / 2  # (T, 1): one body
        zeros = np.zeros_like(half)
        quaternions = np.stack([zeros, np.sin(half), zeros, np.cos(half)], axis=-1).astype(np.float32)
        translations = np.broadcast_to(self.PIVOT, (*half.shape, 3)).astype(np.float32)
        return translations, quaternions

    def bounds(self, env: Any) -> tuple[np.ndarray, np.ndarray]:
        reach = np.array([1.0, 0.0, 1.0]) * self.ROD_LENGTH + self.ROD_RADIUS  # wherever the rod swings
        return self.PIVOT - reach, self.PIVOT + reach
