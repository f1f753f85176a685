"""Index maps between a compiled PROBE scene and batched state arrays.

Both the composer tasks (one scene, through ``physics.model.ptr``) and the batched TorchRL env
(many scenes, through ``mujoco.rollout``) read and write the simulation through
:class:`SceneLayout`, so there is exactly one place that knows where the Go1's joints, the boxes
and the sensors live in ``qpos``, ``qvel`` and ``sensordata``.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import mujoco
import numpy as np

from probe.envs.go1 import DEFAULT_JOINT_POS, STAND_HEIGHT
from probe.envs.scenes import Scene

__all__ = ["SceneLayout", "quat_to_yaw", "yaw_to_quat", "rotate_world_to_body", "projected_gravity"]


def quat_to_yaw(q: np.ndarray) -> np.ndarray:
    """Yaw (rad) of (..., 4) quaternions (w, x, y, z)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def yaw_to_quat(yaw: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions of rotations by ``yaw`` about z."""
    yaw = np.asarray(yaw, dtype=float)
    out = np.zeros(yaw.shape + (4,))
    out[..., 0] = np.cos(yaw / 2)
    out[..., 3] = np.sin(yaw / 2)
    return out


def rotate_world_to_body(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotates world vectors v (..., 3) into the frame of quaternions q (..., 4): R(q)^T v."""
    w = q[..., :1]
    u = -q[..., 1:]  # conjugate
    t = 2 * _cross(u, v)
    return v + w * t + _cross(u, t)


def _cross(a, b):
    # np.cross's axis handling, and np.stack's, cost more than the arithmetic for small batches.
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = ay * bz - az * by
    out[..., 1] = az * bx - ax * bz
    out[..., 2] = ax * by - ay * bx
    return out


_DOWN = np.array([0.0, 0.0, -1.0])


def projected_gravity(q: np.ndarray) -> np.ndarray:
    """Unit gravity direction in the body frame, (..., 3); (0, 0, -1) when upright."""
    return rotate_world_to_body(q, np.broadcast_to(_DOWN, q.shape[:-1] + (3,)))


@dataclass
class SceneLayout:
    """Addresses in a compiled model. Build with :meth:`from_model` and the entity names."""

    nq: int
    nv: int
    nu: int
    nsensordata: int
    root_qpos: np.ndarray  # (7,)
    root_qvel: np.ndarray  # (6,)
    joint_qpos: np.ndarray  # (12,)
    joint_qvel: np.ndarray  # (12,)
    actuator_ids: np.ndarray  # (12,)
    torque_sensor: np.ndarray  # (12,) sensordata addresses
    foot_sensor: np.ndarray  # (4,) addresses of "found" of foot-floor contact sensors
    box_static: np.ndarray  # (S,) bool
    box_body: np.ndarray  # (S,) body ids
    box_geom: np.ndarray  # (S,) geom ids
    box_qpos: np.ndarray  # (S, 7) qpos addresses, -1 for static boxes
    box_qvel: np.ndarray  # (S, 6) qvel addresses, -1 for static boxes
    robot_box_force: np.ndarray  # (S, 3) sensordata addresses of the robot->box net force
    box_box_force: np.ndarray  # (S, S, 3) addresses of box i <-> box j net force, -1 on the diagonal
    floor_geom: int
    foot_geoms: np.ndarray  # (4,)

    @property
    def n_slots(self) -> int:
        return self.box_body.shape[0]

    @classmethod
    def from_model(cls, model: mujoco.MjModel, *, root_joint: str, joints, actuators, torque_sensors,
                   foot_sensors, box_bodies, box_geoms, box_static, robot_box_sensors, box_box_sensors,
                   floor_geom: str, foot_geoms) -> "SceneLayout":
        """Resolves names (full MJCF names, with composer's ``namespace/`` prefixes) to addresses."""

        def jid(name):
            i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if i < 0:
                raise ValueError(f"compiled model has no joint '{name}'")
            return i

        def oid(kind, name):
            i = mujoco.mj_name2id(model, kind, name)
            if i < 0:
                raise ValueError(f"compiled model has no {kind.name[6:].lower()} '{name}'")
            return i

        def sadr(name):
            return int(model.sensor_adr[oid(mujoco.mjtObj.mjOBJ_SENSOR, name)])

        root = jid(root_joint)
        s = len(box_bodies)
        box_qpos = -np.ones((s, 7), int)  # -1: a static box, fixed to the world
        box_qvel = -np.ones((s, 6), int)
        body_ids = np.array([oid(mujoco.mjtObj.mjOBJ_BODY, b) for b in box_bodies])
        for k, b in enumerate(body_ids):
            # composer puts a free entity's joint on its attachment frame, the box body's parent.
            carrier = b if model.body_jntnum[b] else model.body_parentid[b]
            if carrier > 0 and model.body_jntnum[carrier] == 1:
                j = model.body_jntadr[carrier]
                if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE:
                    raise ValueError(f"box body '{box_bodies[k]}' must be free or fixed, has joint type {model.jnt_type[j]}")
                box_qpos[k] = model.jnt_qposadr[j] + np.arange(7)
                box_qvel[k] = model.jnt_dofadr[j] + np.arange(6)
        bb = -np.ones((s, s, 3), int)
        for (i, j), name in box_box_sensors.items():
            bb[i, j] = bb[j, i] = sadr(name) + 1 + np.arange(3)
        return cls(
            nq=model.nq, nv=model.nv, nu=model.nu, nsensordata=model.nsensordata,
            root_qpos=model.jnt_qposadr[root] + np.arange(7),
            root_qvel=model.jnt_dofadr[root] + np.arange(6),
            joint_qpos=np.array([model.jnt_qposadr[jid(j)] for j in joints]),
            joint_qvel=np.array([model.jnt_dofadr[jid(j)] for j in joints]),
            actuator_ids=np.array([oid(mujoco.mjtObj.mjOBJ_ACTUATOR, a) for a in actuators]),
            torque_sensor=np.array([sadr(n) for n in torque_sensors]),
            foot_sensor=np.array([sadr(n) for n in foot_sensors], int),
            box_static=np.asarray(box_static, bool),
            box_body=body_ids,
            box_geom=np.array([oid(mujoco.mjtObj.mjOBJ_GEOM, g) for g in box_geoms], int),
            box_qpos=box_qpos,
            box_qvel=box_qvel,
            # Sensors are declared with data="found force": the force follows the count.
            robot_box_force=np.array([sadr(n) + 1 + np.arange(3) for n in robot_box_sensors], int).reshape(s, 3),
            box_box_force=bb,
            floor_geom=oid(mujoco.mjtObj.mjOBJ_GEOM, floor_geom),
            foot_geoms=np.array([oid(mujoco.mjtObj.mjOBJ_GEOM, g) for g in foot_geoms]),
        )

    # ------------------------------------------------------------------ writing a scene
    def write_scene(self, model: mujoco.MjModel, qpos: np.ndarray, scene: Scene) -> None:
        """Writes box sizes, masses, inertias, frictions and poses of ``scene``.

        ``model`` is modified in place (its compiled sizes, collision bounds and inertias: no
        recompilation), ``qpos`` (nq,) receives the movable boxes' poses.
        """
        if scene.n_slots != self.n_slots:
            raise ValueError(f"scene has {scene.n_slots} obstacle slots, the arena has {self.n_slots}")
        for k in range(self.n_slots):
            g, b = self.box_geom[k], self.box_body[k]
            half = np.array([scene.w[k], scene.l[k], scene.h[k]]) / 2
            model.geom_size[g] = half
            model.geom_rbound[g] = np.linalg.norm(half)
            model.geom_aabb[g] = np.concatenate([np.zeros(3), half])
            model.geom_friction[g, 0] = scene.friction[k]
            m = scene.mass[k]
            full = 2 * half
            model.body_mass[b] = m
            model.body_inertia[b] = m / 12 * np.array(
                [full[1] ** 2 + full[2] ** 2, full[0] ** 2 + full[2] ** 2, full[0] ** 2 + full[1] ** 2]
            )
            pos = np.array([scene.x[k], scene.y[k], half[2]])
            quat = yaw_to_quat(scene.yaw[k])
            if self.box_static[k]:
                model.body_pos[b] = pos
                model.body_quat[b] = quat
            else:
                qpos[self.box_qpos[k]] = np.concatenate([pos, quat])

    def write_robot_pose(self, qpos: np.ndarray, x=0.0, y=0.0, yaw=0.0, joint_pos=DEFAULT_JOINT_POS,
                         height=STAND_HEIGHT) -> None:
        """Places the Go1 standing at (x, y, yaw) in its home pose."""
        qpos[self.root_qpos] = np.concatenate([[x, y, height], yaw_to_quat(yaw)])
        qpos[self.joint_qpos] = joint_pos

    def write_gains(self, model: mujoco.MjModel, kp: float, kd: float, strength: float = 1.0) -> None:
        """PD gains (Nm/rad, Nm s/rad) and a motor-strength factor on the torque limits' scale."""
        a = self.actuator_ids
        model.actuator_gainprm[a, 0] = kp * strength
        model.actuator_biasprm[a, 1] = -kp * strength
        model.actuator_biasprm[a, 2] = -kd * strength

    # ------------------------------------------------------------------ reading state
    def read(self, qpos: np.ndarray, qvel: np.ndarray, sensordata: np.ndarray) -> dict:
        """Batched readings of (B, nq), (B, nv), (B, nsensordata) arrays; every value is (B, ...).

        Keys: base_pos (3), base_quat (4), base_lin_vel / base_ang_vel (body frame, 3),
        gravity (3), pose (x, y, yaw), planar_vel (ẋ, ẏ, yaw rate; world frame), joint_pos (12),
        joint_vel (12), joint_torque (12), foot_contact (4), box_pose (S, 3), box_height (S,),
        robot_box_force (S, 3), box_box_force (S, S, 3) (zeros on the diagonal).
        """
        b = qpos.shape[0]
        quat = qpos[:, self.root_qpos[3:7]]
        pos = qpos[:, self.root_qpos[:3]]
        # Free-joint qvel: linear velocity in the world frame, angular velocity in the body frame.
        lin_w = qvel[:, self.root_qvel[:3]]
        ang_b = qvel[:, self.root_qvel[3:6]]
        # The velocity and gravity rotated into the trunk frame in one call (the same arithmetic
        # per element as two: this runs at every control step).
        world = np.empty((b, 2, 3))
        world[:, 0] = lin_w
        world[:, 1] = _DOWN
        body = rotate_world_to_body(quat[:, None], world)
        lin_b, gz = body[:, 0], body[:, 1]
        # World yaw rate: z component of the body angular velocity rotated to the world.
        yaw_rate = -(gz * ang_b).sum(-1)
        pose = np.empty((b, 3))
        pose[:, :2] = pos[:, :2]
        pose[:, 2] = quat_to_yaw(quat)
        planar_vel = np.empty((b, 3))
        planar_vel[:, :2] = lin_w[:, :2]
        planar_vel[:, 2] = yaw_rate
        out = {
            "base_pos": pos,
            "base_quat": quat,
            "base_lin_vel": lin_b,
            "base_ang_vel": ang_b,
            "gravity": gz,
            "pose": pose,
            "planar_vel": planar_vel,
            "joint_pos": qpos[:, self.joint_qpos],
            "joint_vel": qvel[:, self.joint_qvel],
            "joint_torque": sensordata[:, self.torque_sensor],
            "foot_contact": (sensordata[:, self.foot_sensor] > 0).astype(np.float64),
        }
        box_pose = np.zeros((b, self.n_slots, 3))
        box_h = np.zeros((b, self.n_slots))
        movable, addr, pairs, pair_addr = self._read_index
        if addr.shape[0]:
            box_pose[:, movable, :2] = qpos[:, addr[:, :2]]
            box_pose[:, movable, 2] = quat_to_yaw(qpos[:, addr[:, 3:7]])
            box_h[:, movable] = qpos[:, addr[:, 2]]
        out["box_pose"] = box_pose  # static boxes are filled in by the caller from the scene
        out["box_height"] = box_h
        out["robot_box_force"] = sensordata[:, self.robot_box_force]
        bb = np.zeros((b, self.n_slots, self.n_slots, 3))
        bb[:, pairs] = sensordata[:, pair_addr]
        out["box_box_force"] = bb
        return out

    @functools.cached_property
    def _read_index(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """What :meth:`read` indexes with, computed once: the movable slots (S,) bool, their qpos
        addresses (m, 7), the box pairs with a force sensor (S, S) bool and its addresses (p, 3)."""
        movable = ~self.box_static
        pairs = self.box_box_force[..., 0] >= 0
        return movable, self.box_qpos[movable], pairs, self.box_box_force[pairs]
