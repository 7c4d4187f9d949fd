"""Forward kinematics and Jacobians of the two 7-hinge arm chains alone, from a MuJoCo model's
constants: what the env's IK needs (and, in kinematic mode, all a control step needs).

MJX's `mjx.kinematics` computes every body of the scene from its tree (one level at a time)
and `mjx.jac` walks the tree again; inside the IK's iterations, for thousands of worlds,
that is most of the env's compiled program. The arms here hang from fixed bodies, so a grasp
site's pose is a product of 7 constant transforms and 7 hinge rotations:

    chains = ArmChains.from_model(mj_model, arm_joints, sites)
    R, p, jac = chains.fk(q)      # q [2, 7] -> rotations [2, 3, 3], positions [2, 3], [2, 6, 7]

The same maths as MuJoCo's `mj_kinematics` (a hinge rotates its body about `jnt_axis` at
`jnt_pos` by `qpos - qpos0`) and `mj_jacSite` (column = (axis x (site - anchor), axis));
tested against MJX's kinematics and `mjx.jac` over random configurations.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np


def _mat(quat: np.ndarray) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(quat, np.float64))
    return out.reshape(3, 3)


def _chain_bodies(model: mujoco.MjModel, body: int) -> list[int]:
    """Bodies from the world's child down to `body`."""
    path = []
    while body != 0:
        path.append(body)
        body = int(model.body_parentid[body])
    return path[::-1]


def _arm_constants(model: mujoco.MjModel, joints: np.ndarray, site: int) -> dict[str, np.ndarray]:
    """One arm's constants: the chain's base pose, per joint the fixed transform from the
    previous joint's (rotated) body frame, axis, anchor and qpos0, and the site's offset."""
    joints = [int(j) for j in joints]
    for j in joints:
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            raise ValueError(f"joint {model.joint(j).name!r}: the arm chains take hinges only")
    joint_body = {int(model.jnt_bodyid[j]): j for j in joints}
    if len(joint_body) != len(joints):
        raise ValueError("the arm chains take one hinge per body")
    bodies = _chain_bodies(model, int(model.site_bodyid[site]))
    first = bodies.index(int(model.jnt_bodyid[joints[0]]))
    R, p = np.eye(3), np.zeros(3)
    links, axes, anchors, qpos0 = [], [], [], []
    for i, b in enumerate(bodies):
        if i >= first and b not in joint_body and model.body_jntnum[b] > 0:
            raise ValueError(f"body {model.body(b).name!r} on the arm chain has joints that are "
                             f"not the arm's")
        if i < first and model.body_jntnum[b] > 0:
            raise ValueError(f"body {model.body(b).name!r} above the arm moves; the arm chains "
                             f"need a fixed base")
        # Compose this body's offset onto the frame carried since the last joint.
        p = p + R @ model.body_pos[b]
        R = R @ _mat(model.body_quat[b])
        if b in joint_body:
            j = joint_body[b]
            links.append((R, p))
            axes.append(model.jnt_axis[j])
            anchors.append(model.jnt_pos[j])
            qpos0.append(model.qpos0[model.jnt_qposadr[j]])
            R, p = np.eye(3), np.zeros(3)
    if [int(model.jnt_bodyid[j]) for j in joints] != [b for b in bodies if b in joint_body]:
        raise ValueError("the arm joints must be given in chain order, base first")
    site_R = R @ _mat(model.site_quat[site])
    site_p = p + R @ model.site_pos[site]
    return {
        "link_R": np.stack([r for r, _ in links]), "link_p": np.stack([t for _, t in links]),
        "axis": np.stack(axes), "anchor": np.stack(anchors), "qpos0": np.asarray(qpos0),
        "site_R": site_R, "site_p": site_p,
    }


def _rotation(axis: jax.Array, angle: jax.Array) -> jax.Array:
    """Rodrigues: rotations [..., 3, 3] about unit `axis` [..., 3] by `angle` [...]."""
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    zero = jnp.zeros_like(x)
    K = jnp.stack([jnp.stack([zero, -z, y], -1), jnp.stack([z, zero, -x], -1),
                   jnp.stack([-y, x, zero], -1)], -2)
    s, c = jnp.sin(angle)[..., None, None], jnp.cos(angle)[..., None, None]
    return jnp.eye(3) + s * K + (1 - c) * (K @ K)


@dataclasses.dataclass(frozen=True)
class ArmChains:
    """Both arms' constants, stacked [2, ...] (left, right); `fk` is jittable and vmaps."""

    link_R: jax.Array
    """[2, 7, 3, 3] fixed rotation from the previous joint's rotated frame (the world for the
    first) to joint j's body frame."""
    link_p: jax.Array
    """[2, 7, 3] its translation."""
    axis: jax.Array
    """[2, 7, 3] hinge axes in their bodies' frames (`jnt_axis`)."""
    anchor: jax.Array
    """[2, 7, 3] hinge anchors in their bodies' frames (`jnt_pos`)."""
    qpos0: jax.Array
    """[2, 7] the joints' reference positions (MuJoCo rotates by `qpos - qpos0`)."""
    site_R: jax.Array
    """[2, 3, 3] the site's rotation in the last joint's rotated frame."""
    site_p: jax.Array
    """[2, 3] the site's position there."""

    @classmethod
    def from_model(cls, model: mujoco.MjModel, arm_joints, sites) -> ArmChains:
        """From `model`'s constants: `arm_joints` [2, 7] joint ids base first, `sites` [2]."""
        arms = [_arm_constants(model, np.asarray(j), int(s)) for j, s in zip(arm_joints, sites, strict=True)]
        return cls(**{k: jnp.asarray(np.stack([a[k] for a in arms]), jnp.float32) for k in arms[0]})

    def fk(self, q: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Site rotations [2, 3, 3], positions [2, 3] and Jacobians [2, 6, 7] (linear rows,
        then angular, world frame) at arm configurations `q` [2, 7]."""
        R = jnp.broadcast_to(jnp.eye(3), (2, 3, 3))
        p = jnp.zeros((2, 3))
        rot = _rotation(self.axis, q - self.qpos0)  # [2, 7, 3, 3]
        axes, anchors = [], []
        for j in range(self.axis.shape[1]):
            p = p + jnp.einsum("aij,aj->ai", R, self.link_p[:, j])
            R = R @ self.link_R[:, j]
            anchor = p + jnp.einsum("aij,aj->ai", R, self.anchor[:, j])
            axes.append(jnp.einsum("aij,aj->ai", R, self.axis[:, j]))
            anchors.append(anchor)
            R = R @ rot[:, j]
            p = anchor - jnp.einsum("aij,aj->ai", R, self.anchor[:, j])
        p_site = p + jnp.einsum("aij,aj->ai", R, self.site_p)
        R_site = R @ self.site_R
        axes, anchors = jnp.stack(axes, 1), jnp.stack(anchors, 1)  # [2, 7, 3]
        jac = jnp.concatenate([jnp.cross(axes, p_site[:, None] - anchors), axes], -1)  # [2, 7, 6]
        return R_site, p_site, jnp.swapaxes(jac, 1, 2)
