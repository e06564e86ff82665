"""The camera rig: corner placement, look-at, and the intrinsics convention."""

import mujoco
import numpy as np
import pytest

from sparsedff.sim.cameras import CV_FROM_MJ, CameraRig, add_cameras, intrinsics, look_at, rig_cameras


def test_rig_cameras_sit_at_the_corners_and_look_at_the_target():
    rig = CameraRig()
    cams = rig_cameras(rig)
    assert [c.name for c in cams] == ["cam0", "cam1", "cam2", "cam3"]
    target = np.asarray(rig.target)
    for cam in cams:
        T = cam.cam_to_world
        R = T[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        eye = T[:3, 3]
        assert eye[2] == pytest.approx(rig.height_m)
        assert np.hypot(*(eye[:2] - target[:2])) == pytest.approx(rig.horizontal_distance_m)
        forward = R[:, 2]
        np.testing.assert_allclose(forward, (target - eye) / np.linalg.norm(target - eye), atol=1e-12)
        assert R[2, 1] < 0, "image y (down) must point downwards in the world"
    # one camera per table quadrant (the corners)
    quadrants = {(np.sign(c.cam_to_world[0, 3]), np.sign(c.cam_to_world[1, 3])) for c in cams}
    assert len(quadrants) == 4


def test_target_projects_to_the_principal_point():
    for cam in rig_cameras(CameraRig(width=320, height=200)):
        p = np.linalg.inv(cam.cam_to_world) @ np.array([*CameraRig().target, 1.0])
        uv = cam.K @ (p[:3] / p[2])
        np.testing.assert_allclose(uv[:2], [(320 - 1) / 2, (200 - 1) / 2], atol=1e-9)


def test_look_at_random(rng):
    for _ in range(20):
        eye, target = rng.normal(size=3), rng.normal(size=3)
        T = look_at(eye, target)
        local = np.linalg.inv(T) @ np.array([*target, 1.0])
        np.testing.assert_allclose(local[:2], 0.0, atol=1e-9)
        assert local[2] > 0


def test_intrinsics_match_mujoco_fovy():
    K = intrinsics(45.0, 640, 480)
    assert K[0, 0] == pytest.approx(240 / np.tan(np.deg2rad(22.5)))
    assert K[0, 0] == K[1, 1]


def test_mujoco_camera_orientation_matches_opencv_pose():
    cams = rig_cameras(CameraRig())
    spec = mujoco.MjSpec()
    add_cameras(spec, cams, 45.0)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for i, cam in enumerate(cams):
        np.testing.assert_allclose(data.cam_xpos[i], cam.cam_to_world[:3, 3], atol=1e-9)
        np.testing.assert_allclose(data.cam_xmat[i].reshape(3, 3) @ CV_FROM_MJ, cam.cam_to_world[:3, :3], atol=1e-6)
