"""PyBullet ⇄ controllers: read the robot state, apply what the controller returns, fall back
safely when it fails.

- State reads are batched (one call each for base pose, base velocity, joint states and
  contacts) into a preallocated ``controllers.RobotState``.
- Joints are mapped by name: PyBullet orders the legs FR, FL, RR, RL, the controller
  (Pinocchio) FL, FR, RL, RR.
- PyBullet's base velocity is world-frame; the state carries it as such and
  ``controllers.model`` converts it to Pinocchio's local free-flyer velocity.
- Torques go to the leg and arm joints (``TORQUE_CONTROL``, held over the physics substeps of
  one control tick); the gripper goes to PyBullet's position motor with the controller's force
  bound (its own servo, as on the Z1).
- A ``ControllerError`` (failed QP, NaN state, torque beyond limits) never reaches the robot:
  ``ControlBridge.tick`` applies ``controllers.SafeHold``'s safe command instead and records the
  fault in ``faults``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from controllers import (
    Actuation,
    ControllerError,
    RobotModel,
    RobotState,
    SafeHold,
    WholeBodyController,
)


@dataclass
class Fault:
    t: float
    """[s] sim time"""
    error: str


class ControlBridge:
    """Connects a controller to a robot in a PyBullet client (``world.client``, ``world.robot_id``)."""

    def __init__(self, client: int, robot_id: int, model: RobotModel, read_contacts: bool = True):
        self.client, self.robot_id, self.model = client, robot_id, model
        by_name = {}
        link_by_name = {}
        for i in range(pb.getNumJoints(robot_id, physicsClientId=client)):
            info = pb.getJointInfo(robot_id, i, physicsClientId=client)
            by_name[info[1].decode()] = i
            link_by_name[info[12].decode()] = i
        missing = [n for n in model.joint_names if n not in by_name]
        if missing:
            raise KeyError(f"joints {missing} not in the PyBullet robot; it has {sorted(by_name)}")
        self.pb_index = [by_name[n] for n in model.joint_names]
        """PyBullet joint index of each controller joint (controller order)."""
        g = model.gripper_idx
        self.torque_joints = [j for k, j in enumerate(self.pb_index) if k != g]
        self._torque_sel = np.array([k for k in range(model.n_joints) if k != g])
        self.gripper_pb = self.pb_index[g]
        self.foot_links = np.array([link_by_name[f] for f in model.spec.foot_frames])
        self._foot_slot = {int(link): k for k, link in enumerate(self.foot_links)}
        """PyBullet link index → foot number: a dict lookup per contact point (a held object
        brings dozens of jaw contacts every tick)."""
        self.read_contacts = read_contacts
        self.state = RobotState(model.n_joints)
        self.safe = SafeHold(model.n_joints)
        self.faults: list[Fault] = []
        self.io_ms = 0.0
        for j in self.pb_index:  # disable PyBullet's default velocity motors: pure torque control
            pb.setJointMotorControl2(robot_id, j, pb.VELOCITY_CONTROL, force=0.0, physicsClientId=client)

    def read(self, t: float = 0.0) -> RobotState:
        """Fill and return ``self.state`` from the simulator (no allocation besides PyBullet's)."""
        c, r, s = self.client, self.robot_id, self.state
        pos, quat = pb.getBasePositionAndOrientation(r, physicsClientId=c)
        lin, ang = pb.getBaseVelocity(r, physicsClientId=c)
        s.t = t
        s.base_pos[:] = pos
        s.base_quat[:] = quat
        s.base_lin_vel[:] = lin
        s.base_ang_vel[:] = ang
        js = pb.getJointStates(r, self.pb_index, physicsClientId=c)
        for k, j in enumerate(js):
            s.q[k] = j[0]
            s.dq[k] = j[1]
        if self.read_contacts:
            s.contacts[:] = False
            slot = self._foot_slot
            for cp in pb.getContactPoints(bodyA=r, physicsClientId=c):
                k = slot.get(cp[3])
                if k is not None:
                    s.contacts[k] = True
        return s

    def apply(self, act: Actuation) -> None:
        """Send torques (held until the next ``stepSimulation``) and the gripper servo command."""
        c, r = self.client, self.robot_id
        pb.setJointMotorControlArray(r, self.torque_joints, pb.TORQUE_CONTROL,
                                     forces=act.tau[self._torque_sel].tolist(), physicsClientId=c)
        pb.setJointMotorControl2(r, self.gripper_pb, pb.POSITION_CONTROL, targetPosition=act.gripper_target,
                                 force=act.gripper_max_torque, positionGain=0.1, velocityGain=1.0,
                                 physicsClientId=c)

    def tick(self, controller: WholeBodyController, t: float = 0.0) -> Actuation:
        """Read the state, run one controller tick (or the safe fallback), apply the result."""
        t0 = time.perf_counter()
        state = self.read(t)
        self.io_ms = (time.perf_counter() - t0) * 1e3
        try:
            act = controller.step(state)
            self.safe.good(act)
        except ControllerError as exc:
            act = self.safe.fallback(exc)
            self.faults.append(Fault(t, act.error))
        t1 = time.perf_counter()
        self.apply(act)
        self.io_ms += (time.perf_counter() - t1) * 1e3
        return act
