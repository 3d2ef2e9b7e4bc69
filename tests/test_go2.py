"""MuJoCo and Pinocchio models of the Go2 agree (both are built from example-robot-data's URDF)."""
import mujoco
import numpy as np
import pinocchio as pin
import pytest

from smoothturn import go2


@pytest.fixture(scope="module")
def models():
    m = go2.build_mj_model()
    pm = go2.build_pinocchio_model()
    return m, mujoco.MjData(m), pm, pm.createData()


def random_qpos(rng, m):
    q = go2.standing_qpos()
    q[:3] = rng.uniform(-1, 1, 3)
    quat = rng.normal(size=4)
    q[3:7] = quat / np.linalg.norm(quat)
    lo, hi = m.jnt_range[1:, 0], m.jnt_range[1:, 1]
    q[7:] = rng.uniform(lo, hi)
    return q


def test_sizes_mass_limits(models):
    m, _, pm, _ = models
    assert (m.nq, m.nv, m.nu) == (19, 18, 12) and (pm.nq, pm.nv) == (19, 18)
    assert m.body_subtreemass[m.body("base").id] == pytest.approx(16.085, abs=1e-6)
    assert sum(i.mass for i in pm.inertias) == pytest.approx(16.085, abs=1e-6)
    np.testing.assert_allclose(m.jnt_actfrcrange[1:, 1], go2.TORQUE_LIMIT)
    assert [pm.names[i] for i in range(2, 14)] == list(go2.JOINT_NAMES)
    assert go2.srdf_standing_joint_pos()[1] == pytest.approx(0.785)  # the SRDF's state reads back


def _pd_stand(joint_pos, seconds=5.0):
    """Base height and tilt [rad] after a pure PD stand at the policies' gains (kp 25, kd 0.6)."""
    m = go2.build_mj_model()
    d = mujoco.MjData(m)
    d.qpos[:] = go2.standing_qpos()
    d.qpos[7:] = joint_pos
    for _ in range(int(seconds / m.opt.timestep)):
        d.ctrl[:] = go2.PD_KP * joint_pos  # the actuators add -kp q - kd qd (kp 25, kd 0.6)
        mujoco.mj_step(m, d)
    up = np.array([0, 0, 1.0])
    zb = np.zeros(9)
    mujoco.mju_quat2Mat(zb, d.qpos[3:7])
    return d.qpos[2], float(np.arccos(np.clip(zb.reshape(3, 3)[:, 2] @ up, -1, 1)))


def test_default_pose_is_held_at_policy_gains_and_srdf_pose_is_not():
    """The stand pose every controller shares stays up under a PD stand at kp 25; the SRDF's tips over."""
    h, tilt = _pd_stand(go2.DEFAULT_JOINT_POS)
    assert h > 0.22 and tilt < 0.1
    h_srdf, tilt_srdf = _pd_stand(go2.srdf_standing_joint_pos())
    assert h_srdf < 0.2 or tilt_srdf > 0.5


def test_com_feet_and_jacobians_agree(models):
    """At random configurations: CoM to 1e-9 m, feet to 1e-9 m, foot Jacobians to 1e-8.

    Pinocchio's free-flyer velocity is (v_local, ω_local); MuJoCo's is (v_world, ω_local). The
    MuJoCo Jacobian is mapped with J_pin[:, :3] = J_mj[:, :3] R, J_pin[:, 3:6] = J_mj[:, 3:6].
    """
    m, d, pm, pd = models
    rng = np.random.default_rng(0)
    foot_ids = [m.geom(n).id for n in go2.FOOT_NAMES]
    frame_ids = [pm.getFrameId(n) for n in go2.FOOT_NAMES]
    for _ in range(10):
        qpos = random_qpos(rng, m)
        d.qpos[:] = qpos
        mujoco.mj_forward(m, d)
        q = go2.mj_to_pin_q(qpos)
        pin.forwardKinematics(pm, pd, q)
        pin.updateFramePlacements(pm, pd)
        com = pin.centerOfMass(pm, pd, q)
        np.testing.assert_allclose(com, d.subtree_com[m.body("base").id], atol=1e-9)
        pin.computeJointJacobians(pm, pd, q)
        R = d.xmat[m.body("base").id].reshape(3, 3)
        for gid, fid in zip(foot_ids, frame_ids, strict=True):
            np.testing.assert_allclose(pd.oMf[fid].translation, d.geom_xpos[gid], atol=1e-9)
            jp = np.zeros((3, m.nv))
            mujoco.mj_jac(m, d, jp, None, d.geom_xpos[gid], m.geom_bodyid[gid])
            jp_pin = pin.getFrameJacobian(pm, pd, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
            jp_mapped = jp.copy()
            jp_mapped[:, :3] = jp[:, :3] @ R
            np.testing.assert_allclose(jp_pin, jp_mapped, atol=1e-8)


def test_mass_matrix_agrees(models):
    """Joint-space inertia (with armature) of the leg block agrees to 1e-8."""
    m, d, pm, pd = models
    qpos = random_qpos(np.random.default_rng(1), m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    Mp = pin.crba(pm, pd, go2.mj_to_pin_q(qpos))
    Mp = np.triu(Mp) + np.triu(Mp, 1).T
    np.testing.assert_allclose(Mp[6:, 6:], M[6:, 6:], atol=1e-8)


def test_mesh_visuals_sit_on_their_links(models):
    """The display meshes (render model only) are placed at their URDF links, fused fixed links included."""
    m, d, pm, pd = models
    q = random_qpos(np.random.default_rng(2), m)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    pin.framesForwardKinematics(pm, pd, go2.mj_to_pin_q(q))
    vis = go2.mesh_visuals()
    assert {b for b, _, _ in vis} == {m.body(i).name for i in range(1, m.nbody)}  # every body has a mesh
    for leg in go2.LEGS:
        (T,) = [T for b, p, T in vis if b == f"{leg}_calf" and p.name == "foot_convex.stl"]
        bid = m.body(f"{leg}_calf").id
        foot_w = d.xpos[bid] + d.xmat[bid].reshape(3, 3) @ T[:3, 3]
        np.testing.assert_allclose(foot_w, pd.oMf[pm.getFrameId(f"{leg}_foot")].translation, atol=1e-9)
