"""Helper of ``test_learning_units``: hash the shipped pointer teacher's outputs on a fixed input
(run in a subprocess under a given kernel environment)."""
import hashlib
import sys
from types import SimpleNamespace
import learning
learning.pin_cpu_kernels()
import numpy as np
import torch
from learning.features import TeacherFeaturizer, anchor_row
from learning.policies import as_batch, load_network
net, _ = load_network(sys.argv[1], "teacher")
rng = np.random.default_rng(0)
poses = np.tile(np.eye(4), (64, 1, 1))
poses[:, :3, 3] = rng.normal(0, 0.05, (64, 3))
q, _ = np.linalg.qr(rng.normal(size=(64, 3, 3)))
poses[:, :3, :3] = q * np.sign(np.linalg.det(q))[:, None, None]
grasps = SimpleNamespace(poses=poses, widths=rng.uniform(0.01, 0.08, 64), scores=rng.uniform(0, 1, 64))
T_ab, T_obj, T_ee = np.eye(4), np.eye(4), np.eye(4)
T_ab[:3, 3], T_obj[:3, 3], T_ee[:3, 3] = [0, 0, 0.5], [0.6, 0.1, 0.45], [0.3, 0.0, 0.2]
obs = SimpleNamespace(step=7, base_pose_world=np.eye(4), arm_base_world=T_ab, ee_pose_arm_base=T_ee,
                      ee_goal=np.array([0.3, 0, 0.2, 0, 1.2, 0]), gripper_q=-0.5, gripper_holding=False,
                      base_velocity=np.array([0.1, 0.0]), object_pose_world=T_obj, object_category="mug",
                      table_height=0.4)
feat = TeacherFeaturizer(net.config.n_grasps)
feat.reset(obs, grasps, (0.08, 0.08, 0.1), "mug")
batch = as_batch(feat(obs))
with torch.no_grad():
    out = net.pointer(batch, prev=torch.tensor([[1.0, 0.0]]), anchor=torch.from_numpy(anchor_row(T_ee)).float()[None])
h = hashlib.sha256()
for k in sorted(out):
    h.update(out[k].detach().numpy().tobytes())
print(h.hexdigest())
