"""State validity for one arm's motion, from MuJoCo's collision detection on the full task.

`ArmCollisionChecker(model, side, base_qpos)` owns a private copy of the scene model and a
scratch `MjData`. A query writes the arm's 7 joints into `base_qpos` (every other joint: the
current state), runs `mj_kinematics` + `mj_collision`, and calls the state invalid when a
contact that can change during this arm's motion penetrates deeper than the clearance allows.

Which contacts count (how the copy is configured; the scene's own model is never touched):

- Only pairs with at least one *moving* geom: the planned arm's subtree (links 1-7, F/T,
  gripper, fingers) and an attached object. Every other pair is fixed while this arm moves,
  so it is filtered at the broadphase (static geoms keep contype 1 and get conaffinity 0,
  moving ones have both 1). That drops contacts that are permanent for this query: the
  bottle resting on the table, the other arm against the torso, the telescoping torso
  (also excluded by the scene itself). The scene's own `<exclude>` pairs stay excluded
  (e.g. bottle vs the right fingers: a right-arm plan cannot see those fingers hit the bottle).
- Adjacent links: MuJoCo's parent filter already skips body/parent pairs, and bodies welded
  by fixed joints (arm_7 -> tool -> F/T -> gripper) share one weld body, which it skips too.
- Exact duplicate geoms (the URDF import turns each visual *and* collision mesh into a
  colliding geom; most links carry the same STL twice) are switched off: same result, half
  the narrow phase.
- Misplaced torso geoms (an assets problem, see `misplaced_geoms`): `assets/urdf.py` replaces
  each COLLADA collision mesh by its link's visual STL at the collision's origin. For
  `torso_lift_link` that turns the two *shoulder* collisions into two whole-torso hulls
  shifted 0.13 m back and 0.17/0.19 m sideways, which swallow arm links 2-4 at `home`
  (15-17 cm deep; in simulation they throw both arms off `home`). They are switched off
  here; the torso's core hull stays.
- `allowed_bodies`: contacts between those bodies and the planned arm's gripper (gripper link
  and fingers) are ignored (grasping the bottle).
- `attached_body`: a free body carried rigidly by the gripper (the grasped bottle); its pose
  follows the grasp frame with the offset it has in `base_qpos`, it becomes a moving body,
  and its contacts with the gripper are ignored.

Clearance: moving geoms get `geom_margin = clearance_m` in the copy, so contacts closer than
that are generated; a state is invalid when a counted contact between a moving and a fixed
body has dist < clearance_m - `tolerance_m`, or one between two moving bodies (links of the
arm, which sit millimetres apart across their joints) has dist < -tolerance_m. With clearance
0 both read "penetration deeper than the tolerance".

Plain numpy in, plain numpy out: a spawned planner worker rebuilds the model with
`assets.scenes.load(scene)` and makes its own checker.
"""

from __future__ import annotations

import copy
import dataclasses

import mujoco
import numpy as np

from bottlefarm.assets import constants as C


@dataclasses.dataclass(frozen=True)
class Contact:
    body1: str
    body2: str
    geom1: int
    geom2: int
    dist_m: float  # signed distance, negative = penetration


def _subtree(model: mujoco.MjModel, root: int) -> np.ndarray:
    """[nbody] bool: bodies in the subtree of `root` (inclusive)."""
    inside = np.zeros(model.nbody, bool)
    inside[root] = True
    for b in range(root + 1, model.nbody):  # MuJoCo orders bodies parents first
        inside[b] = inside[model.body_parentid[b]]
    return inside


def duplicate_geoms(model: mujoco.MjModel) -> list[int]:
    """Colliding geoms identical to an earlier colliding geom of the same body (type, mesh, size, pose)."""
    seen = {}
    out = []
    for g in range(model.ngeom):
        if model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0:
            continue  # visual only
        key = (
            int(model.geom_bodyid[g]), int(model.geom_type[g]), int(model.geom_dataid[g]),
            *np.round(model.geom_size[g], 9), *np.round(model.geom_pos[g], 9), *np.round(model.geom_quat[g], 9),
        )
        if key in seen:
            out.append(g)
        else:
            seen[key] = g
    return out


def misplaced_geoms(model: mujoco.MjModel) -> list[int]:
    """`torso_lift_link` mesh geoms that repeat the link's first (visual) mesh at another pose.

    These are the two shoulder collisions whose COLLADA mesh was replaced by the whole torso
    STL (see the module docstring). Once assets convert the `.dae` meshes the shoulders have
    their own mesh and this returns [].
    """
    body = model.body(C.TORSO_LIFT_LINK).id
    first_pose = {}
    out = []
    for g in range(model.ngeom):
        if model.geom_bodyid[g] != body or model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
            continue
        pose = np.concatenate([model.geom_pos[g], model.geom_quat[g]])
        ref = first_pose.setdefault(int(model.geom_dataid[g]), pose)
        if np.abs(pose - ref).max() > 1e-6:
            out.append(g)
    return out


class ArmCollisionChecker:
    """Is one arm's configuration collision-free, given the rest of the scene? (see module doc)"""

    def __init__(
        self,
        model: mujoco.MjModel,
        side: str,
        base_qpos: np.ndarray,
        *,
        clearance_m: float = 0.0,
        tolerance_m: float = 1e-4,
        allowed_bodies: tuple[str, ...] = (),
        attached_body: str | None = None,
    ):
        if side not in C.SIDES:
            raise ValueError(f"side must be one of {C.SIDES}, got {side!r}")
        if clearance_m < 0 or tolerance_m < 0:
            raise ValueError(f"clearance_m and tolerance_m must be >= 0, got {clearance_m}, {tolerance_m}")
        self.side = side
        self.clearance_m = float(clearance_m)
        self.tolerance_m = float(tolerance_m)
        m = copy.deepcopy(model)
        self.model = m
        self.data = mujoco.MjData(m)
        self.qpos_adr = np.array([m.joint(j).qposadr[0] for j in C.ARM_JOINTS[side]])
        self.q_low = np.array([m.joint(j).range[0] for j in C.ARM_JOINTS[side]])
        self.q_high = np.array([m.joint(j).range[1] for j in C.ARM_JOINTS[side]])

        moving = _subtree(m, m.body(C.ARM_JOINTS[side][0].replace("_joint", "_link")).id)
        gripper = _subtree(m, m.body(f"gripper_{side}_link").id)
        self._attached = None
        if attached_body is not None:
            b = m.body(attached_body)
            jnt = [j for j in range(m.njnt) if m.jnt_bodyid[j] == b.id and m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
            if not jnt:
                raise ValueError(f"attached_body {attached_body!r} has no free joint; only a free body can be carried")
            self._attached = (b.id, int(m.jnt_qposadr[jnt[0]]))
            carried = _subtree(m, b.id)
            moving |= carried
            gripper_or_carried = gripper | carried
        self.moving_bodies = moving
        allowed = np.zeros(m.nbody, bool)
        for name in allowed_bodies:
            allowed |= _subtree(m, m.body(name).id)
        # Pairs (as body masks) whose contacts are ignored: allowed x gripper, carried x gripper.
        self._ignore = [(allowed, gripper)]
        if self._attached is not None:
            self._ignore.append((carried, gripper_or_carried))

        self.disabled_geoms = sorted(set(duplicate_geoms(m)) | set(misplaced_geoms(m)))
        for g in range(m.ngeom):
            if m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0:
                continue  # never collides (e.g. the bottle neck)
            if moving[m.geom_bodyid[g]]:
                m.geom_contype[g], m.geom_conaffinity[g] = 1, 1
                m.geom_margin[g] = self.clearance_m
            else:
                m.geom_contype[g], m.geom_conaffinity[g] = 1, 0
        for g in self.disabled_geoms:
            m.geom_contype[g], m.geom_conaffinity[g] = 0, 0
        self.set_base_qpos(base_qpos)

    def set_base_qpos(self, base_qpos: np.ndarray) -> None:
        """The scene state [nq] that every query starts from (other arm, torso, bottle...)."""
        base_qpos = np.asarray(base_qpos, float)
        if base_qpos.shape != (self.model.nq,):
            raise ValueError(f"base_qpos must be [{self.model.nq}] (the scene's qpos), got shape {base_qpos.shape}")
        self.base_qpos = base_qpos.copy()
        if self._attached is not None:
            # Attached body pose relative to the grasp frame, frozen at the base state.
            d = self.data
            d.qpos[:] = self.base_qpos
            mujoco.mj_kinematics(self.model, d)
            g = d.body(C.GRASP_FRAME[self.side])
            b = self._attached[0]
            R_g = g.xmat.reshape(3, 3)
            self._rel_pos = R_g.T @ (d.xpos[b] - g.xpos)
            self._rel_rot = R_g.T @ d.xmat[b].reshape(3, 3)

    def _update(self, q_arm: np.ndarray) -> None:
        q_arm = np.asarray(q_arm, float)
        if q_arm.shape != (7,):
            raise ValueError(f"q_arm must be the arm's 7 joint values, got shape {q_arm.shape}")
        d = self.data
        d.qpos[:] = self.base_qpos
        d.qpos[self.qpos_adr] = q_arm
        if self._attached is not None:
            mujoco.mj_kinematics(self.model, d)
            g = d.body(C.GRASP_FRAME[self.side])
            R_g = g.xmat.reshape(3, 3)
            adr = self._attached[1]
            d.qpos[adr : adr + 3] = g.xpos + R_g @ self._rel_pos
            quat = np.zeros(4)
            mujoco.mju_mat2Quat(quat, (R_g @ self._rel_rot).reshape(9))
            d.qpos[adr + 3 : adr + 7] = quat
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_collision(self.model, d)

    def _violates(self, c) -> tuple[bool, int, int]:
        m = self.model
        b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
        # Links of the same arm sit millimetres apart across their joints: penetration only.
        both_moving = self.moving_bodies[b1] and self.moving_bodies[b2]
        limit = -self.tolerance_m if both_moving else self.clearance_m - self.tolerance_m
        if c.dist >= limit:
            return False, b1, b2
        for a, b in self._ignore:
            if (a[b1] and b[b2]) or (a[b2] and b[b1]):
                return False, b1, b2
        return True, b1, b2

    def ignores(self, body1: str, body2: str) -> bool:
        """Whether contacts between these two bodies are ignored by `allowed_bodies` / `attached_body`."""
        b1, b2 = self.model.body(body1).id, self.model.body(body2).id
        return any((a[b1] and b[b2]) or (a[b2] and b[b1]) for a, b in self._ignore)

    def contacts(self, q_arm: np.ndarray) -> list[Contact]:
        """Contacts that make `q_arm` [7] invalid (empty when it is valid)."""
        self._update(q_arm)
        m, d = self.model, self.data
        out = []
        for i in range(d.ncon):
            c = d.contact[i]
            bad, b1, b2 = self._violates(c)
            if bad:
                out.append(Contact(m.body(b1).name, m.body(b2).name, int(c.geom1), int(c.geom2), float(c.dist)))
        return out

    def in_limits(self, q_arm: np.ndarray) -> bool:
        q_arm = np.asarray(q_arm, float)
        return bool(np.all(q_arm >= self.q_low - 1e-9) and np.all(q_arm <= self.q_high + 1e-9))

    def is_valid(self, q_arm: np.ndarray) -> bool:
        """Within the joint limits and free of counted contacts."""
        if not self.in_limits(q_arm):
            return False
        self._update(q_arm)
        d = self.data
        return not any(self._violates(d.contact[i])[0] for i in range(d.ncon))

    def first_invalid(self, path: np.ndarray, max_step_rad: float = 0.005) -> int | None:
        """Densely check the polyline `path` [N, 7]; None if free, else the first bad waypoint
        index i (the state at or just after waypoint i, on segment i -> i+1, is invalid).

        Each segment is split so that no joint moves more than `max_step_rad` between checks.
        """
        path = np.asarray(path, float)
        if path.ndim != 2 or path.shape[1] != 7:
            raise ValueError(f"path must be [N, 7], got shape {path.shape}")
        if not self.is_valid(path[0]):
            return 0
        for i in range(len(path) - 1):
            a, b = path[i], path[i + 1]
            n = max(1, int(np.ceil(np.abs(b - a).max() / max_step_rad)))
            for s in np.arange(1, n + 1) / n:
                if not self.is_valid(a + s * (b - a)):
                    return i
        return None


def describe(contacts: list[Contact]) -> str:
    """One line per offending pair, deepest first (for error messages)."""
    pairs = {}
    for c in contacts:
        key = (c.body1, c.body2)
        pairs[key] = min(pairs.get(key, np.inf), c.dist_m)
    return "; ".join(f"{a}-{b} {d * 1e3:.1f} mm" for (a, b), d in sorted(pairs.items(), key=lambda kv: kv[1]))
