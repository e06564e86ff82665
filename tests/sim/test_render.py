"""Depth noise model and the renderer on a tiny scene."""

import mujoco
import numpy as np
import pytest
import trimesh

from sparsedff.sim import builder
from sparsedff.sim.assets import BodySpec, CollisionShape, ObjectAsset, VisualPart
from sparsedff.sim.cameras import CameraRig, add_cameras, rig_cameras
from sparsedff.sim.render import DepthNoise, ViewRenderer


def test_zero_noise_is_identity(rng):
    depth = rng.uniform(0.3, 2.0, size=(40, 50))
    depth[rng.random(depth.shape) < 0.1] = 0.0
    np.testing.assert_array_equal(DepthNoise(sigma_at_1m=0.0).apply(depth, rng), depth)


def test_noise_grows_with_depth_squared(rng):
    noise = DepthNoise(sigma_at_1m=0.002, dropout=0.0, bias_per_sigma=0.0)
    stds = []
    for z in (0.5, 1.0, 2.0):
        depth = np.full((200, 200), z)
        noisy = noise.apply(depth, rng)
        stds.append((noisy - depth).std())
    np.testing.assert_allclose(stds, [0.002 * 0.25, 0.002, 0.002 * 4], rtol=0.1)


def test_each_image_gets_its_own_depth_offset(rng):
    noise = DepthNoise(sigma_at_1m=0.002, dropout=0.0, bias_per_sigma=1.0)
    depth = np.full((100, 100), 1.0)
    offsets = [np.mean(noise.apply(depth, rng) - depth) for _ in range(200)]
    assert np.std(offsets) == pytest.approx(0.002, rel=0.15)
    assert abs(np.mean(offsets)) < 0.0005


def test_noise_drops_readings_at_depth_edges_and_keeps_invalid_pixels_invalid(rng):
    depth = np.full((100, 100), 0.8)
    depth[:, 50:] = 1.2
    depth[:10] = 0.0
    noisy = DepthNoise(sigma_at_1m=0.001, dropout=0.0, edge_dropout=1.0).apply(depth, rng)
    assert np.all(noisy[:10] == 0.0)
    assert np.all(noisy[20:, 49:51] == 0.0), "readings at a 40 cm jump must drop out"
    assert np.all(noisy[20:, :48] > 0.0) and np.all(noisy[20:, 52:] > 0.0)


def _ball_asset(radius: float) -> ObjectAsset:
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    verts = np.asarray(sphere.vertices) + [0.0, 0.0, radius]
    part = VisualPart("object", verts, np.asarray(sphere.faces, dtype=np.int64), rgba=(0.8, 0.2, 0.2, 1.0))
    body = BodySpec(
        name="ball", parent=None, mass=0.1, visuals=(part,),
        collisions=(CollisionShape("sphere", (radius,), (0.0, 0.0, radius)),),
    )
    return ObjectAsset("ball", "mesh", (body,))


@pytest.fixture(scope="module")
def ball_scene():
    rig = CameraRig(width=160, height=120)
    physics = builder.PhysicsConfig()
    spec = builder.new_spec(physics, builder.TableConfig(), (rig.width, rig.height))
    builder.add_object(spec, _ball_asset(0.04), "object", builder.Placement((0.02, -0.03)), physics)
    cams = rig_cameras(rig)
    add_cameras(spec, cams, rig.fovy_deg)
    model = spec.compile()
    data = mujoco.MjData(model)
    builder.rest_on_table(model, data, "object")
    builder.settle(model, data)
    return model, data, cams


def test_ball_rests_on_the_table(ball_scene):
    model, data, _ = ball_scene
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object/ball")
    centre = data.xpos[bid] + data.xmat[bid].reshape(3, 3) @ [0.0, 0.0, 0.04]
    assert centre[2] == pytest.approx(0.04, abs=0.002)
    np.testing.assert_allclose(centre[:2], [0.02, -0.03], atol=0.005)


def test_rendered_depth_backprojects_onto_the_sphere_and_the_table(ball_scene):
    model, data, cams = ball_scene
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object/ball")
    centre = data.xpos[bid] + data.xmat[bid].reshape(3, 3) @ [0.0, 0.0, 0.04]
    ball_geoms = builder.geoms_of(model, "object", builder.VISUAL_GROUP)
    with ViewRenderer(model, 160, 120) as renderer:
        for cam in cams:
            view = renderer.render(data, cam.name)
            assert view.color.shape == (120, 160, 3) and view.color.dtype == np.uint8
            v, u = np.nonzero(view.depth_m > 0)
            z = view.depth_m[v, u]
            rays = np.linalg.inv(cam.K) @ np.stack([u, v, np.ones_like(u)]).astype(float)
            world = (cam.cam_to_world[:3, :3] @ (rays * z) + cam.cam_to_world[:3, 3:]).T
            on_ball = np.isin(view.geom[v, u], ball_geoms)
            assert on_ball.sum() > 100
            err_ball = np.abs(np.linalg.norm(world[on_ball] - centre, axis=1) - 0.04)
            assert np.median(err_ball) < 5e-4
            assert np.median(np.abs(world[~on_ball, 2])) < 5e-4, "table points lie on z = 0"
            assert np.all(view.geom[view.depth_m == 0] == -1)
