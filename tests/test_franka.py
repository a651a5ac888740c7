"""Franka protocol: the Panda rig, grasps, exploration steps, labels and their round trip, rejections."""
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from tacsim.protocols import franka
from tacsim.errors import UserError
from tacsim.protocols.franka_robot import FINGER_LINKS, GRASP_LINK, SENSOR_LINKS, SIDES, finger_T_sensor
from tacsim.probes import tool_objects
from tacsim.probes.raster import heightfield
from tacsim.sensors import load_sensor


@pytest.fixture(scope="module")
def parts():
    """(sensor, box tool, screwdriver tool)."""
    tools = {t.name: t for t in tool_objects()}
    return load_sensor("mini"), tools["box"], tools["screwdriver"]


def _gap(sensor, probe_z):
    g = sensor.grid
    return float(torch.where(g.gel_mask.bool(), probe_z - g.surface_z, torch.tensor(float("inf"))).min())


@pytest.fixture(scope="module")
def robot():
    """One pybullet Panda shared by the tests' rigs (loading the URDF is the slow part of a rig)."""
    from tacsim.protocols.franka_robot import PandaRobot

    r = PandaRobot()
    yield r
    r.close()


@pytest.fixture(scope="module")
def box_steps(parts):
    sensor, box, _ = parts
    rig = franka.FrankaRig(sensor, box, init_pose=0, seed=3)
    steps = list(rig.trajectory(0, 6))
    yield rig, steps
    rig.close()


def test_sensor_links_face_each_other_at_the_fingertips(box_steps):
    rig, steps = box_steps
    robot = rig.robot
    assert all(SENSOR_LINKS[s] in robot.link for s in SIDES)
    robot.set_joints(steps[0].joints)
    T = {s: robot.sensor_pose(s) for s in SIDES}
    # The URDF's fixed joints reproduce the documented finger -> sensor transform.
    for s in SIDES:
        np.testing.assert_allclose(robot.link_pose(FINGER_LINKS[s]) @ finger_T_sensor(s), T[s], atol=1e-6)
    z_left, z_right = T["left"][:3, 2], T["right"][:3, 2]
    assert z_left @ z_right == pytest.approx(-1.0, abs=1e-6)  # gels face each other
    between = T["right"][:3, 3] - T["left"][:3, 3]
    assert between @ z_left > 0  # the right sensor lies in front of the left gel
    np.testing.assert_allclose(np.cross(between, z_left), 0.0, atol=1e-6)  # on its axis
    # Gel centres sit level with the grasp target, each on its finger's closing line.
    grasp = robot.link_pose(GRASP_LINK)[:3, 3]
    q_left, q_right = steps[0].joints[7:]
    np.testing.assert_allclose(T["left"][:3, 3] + q_left * z_left, grasp, atol=1e-6)
    np.testing.assert_allclose(T["right"][:3, 3] + q_right * z_right, grasp, atol=1e-6)
    # Gap between the gels = the two finger openings (zero standoff).
    assert np.linalg.norm(between) == pytest.approx(steps[0].joints[7] + steps[0].joints[8], abs=1e-6)


def test_every_step_touches_both_gels(parts, box_steps):
    sensor, box, _ = parts
    rig, steps = box_steps
    assert len(steps) == 12 and [s.side for s in steps[:2]] == ["left", "right"]
    assert [s.step for s in steps[::2]] == list(range(6))
    for s in steps:
        probe_z = s.probe_z
        assert _gap(sensor, probe_z) == pytest.approx(0.0, abs=1e-4)  # first touch on the undeformed gel
        # The stored height field is the object rasterised at the labelled pose.
        again = heightfield(sensor.grid, box.mesh, s.T_sensor_object)
        finite = torch.isfinite(again)
        assert torch.equal(finite, torch.isfinite(probe_z))
        assert float((again[finite] - probe_z[finite]).abs().max()) < 1e-3
        assert 0.0 <= s.joints[7] <= 0.04 and 0.0 <= s.joints[8] <= 0.04
        assert s.force_N > 0
    # The openings add up to the object's width across the jaws, a little more when the motion tilts it.
    width_m = box.mesh.extents[1] / 1000.0
    widths = [s.joints[7] + s.joints[8] for s in steps[::2]]
    assert min(widths) >= width_m - 1e-4 and max(widths) < width_m + 0.015


def test_labels_round_trip(box_steps):
    rig, steps = box_steps
    for s in steps:
        assert set(franka.POSE_KEYS) <= set(s.labels)
        T = franka.labels_to_pose(s.labels)
        np.testing.assert_allclose(T, s.T_sensor_object, atol=1e-6)
        # Recompute the sensor frame from the recorded joints: sensor pose · label pose = the object's pose.
        T_ws = rig.sensor_pose(s.joints, s.side)
        np.testing.assert_allclose(T_ws, s.T_world_sensor, atol=1e-6)
        np.testing.assert_allclose(T_ws @ T, rig.T_world_object, atol=1e-6)
        assert s.labels["quat_w"] >= 0
        assert s.labels["obj_name"] == rig.tool.name and s.labels["obj_idx"] == rig.tool.obj_idx
        assert (s.labels["side"], s.labels["step"], s.labels["trajectory"]) == (s.side, s.step, 0)
    # Arbitrary poses, including ones whose quaternion comes out with w < 0.
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    for R in Rotation.random(20, random_state=1):
        T = np.eye(4)
        T[:3, :3] = R.as_matrix()
        T[:3, 3] = rng.uniform(-50, 50, 3)
        np.testing.assert_allclose(franka.labels_to_pose(franka.pose_to_labels(T)), T, atol=1e-9)


def test_rejected_poses_are_not_emitted(parts, robot):
    sensor, box, _ = parts
    with franka.FrankaRig(sensor, box, init_pose=0, seed=1, translation_mm=20.0, rotation_deg=25.0,
                          robot=robot) as rig:
        far = rig.T_world_grasp.copy()
        far[:3, 3] += (1500.0, 0.0, 0.0)  # 2 m from the base: out of reach
        assert rig.grasp_at(far) == ("unreachable", None)
        beside = rig.T_world_grasp.copy()
        beside[:3, 3] += (0.0, 0.0, 60.0)  # gels 60 mm above the 60 mm tall box's centre: over nothing
        assert rig.grasp_at(beside) == ("no_contact", None)
        before = dict(rig.stats)
        steps = list(rig.trajectory(2, 8))
        rejected = sum(rig.stats[r] - before[r] for r in franka.REJECT_REASONS)
        assert rejected > 0 and rig.stats["accepted"] - before["accepted"] == 8
        for s in steps:
            assert _gap(sensor, s.probe_z) == pytest.approx(0.0, abs=1e-4)
            assert np.all(s.joints[:7] >= rig.robot.lower[:7]) and np.all(s.joints[:7] <= rig.robot.upper[:7])


def test_impossible_exploration_is_one_clear_error(parts, robot):
    sensor, box, _ = parts
    with franka.FrankaRig(sensor, box, init_pose=0, seed=0, max_attempts_per_step=5, robot=robot) as rig:
        rig.translation_mm = np.full(3, 500.0)  # every motion leaves the object
        with pytest.raises(UserError, match="rejected"):
            list(rig.trajectory(0, 1))


def test_same_seed_same_labels_whatever_the_order(parts, robot):
    sensor, _, tool = parts
    with franka.FrankaRig(sensor, tool, init_pose=1, seed=7, robot=robot) as a, \
            franka.FrankaRig(sensor, tool, init_pose=1, seed=7, robot=robot) as b:
        la = [s.labels for s in a.trajectory(0, 2)] + [s.labels for s in a.trajectory(1, 2)]
        lb_1 = [s.labels for s in b.trajectory(1, 2)]  # trajectory 1 first: same result
        lb_0 = [s.labels for s in b.trajectory(0, 2)]
        assert la == lb_0 + lb_1
    with franka.FrankaRig(sensor, tool, init_pose=1, seed=8, robot=robot) as c:
        assert [s.labels for s in c.trajectory(0, 2)] != la[:4]
        # A rig with its own pybullet robot gives the same labels as those sharing one.
        with franka.FrankaRig(sensor, tool, init_pose=1, seed=7) as d:
            assert [s.labels for s in d.trajectory(0, 2)] == la[:4]
        assert d.robot.client is None and robot.client is not None  # a rig closes only its own robot


def test_init_poses_differ_and_force_comes_from_the_sensor_range(parts, robot):
    sensor, box, _ = parts
    grasps = []
    for k in sorted(franka.INIT_POSES):
        with franka.FrankaRig(sensor, box, init_pose=k, seed=0, robot=robot) as rig:
            grasps.append(rig.T_world_grasp)
            forces = {s.force_N for s in rig.trajectory(0, 1)} | {s.force_N for s in rig.trajectory(1, 1)}
            lo, hi = sensor.force_range_N
            assert len(forces) == 2 and all(lo <= f <= hi for f in forces)
    for i in range(len(grasps)):
        for j in range(i):
            assert not np.allclose(grasps[i], grasps[j])
    with franka.FrankaRig(sensor, box, init_pose=0, grip_force_N=2.5, robot=robot) as rig:
        assert {s.force_N for s in rig.trajectory(0, 1)} == {2.5}


def test_bad_input_is_one_user_error(parts):
    sensor, box, _ = parts
    with pytest.raises(UserError, match=r"init_pose=7: allowed values are \[0, 1, 2, 3\]"):
        franka.FrankaRig(sensor, box, init_pose=7)
    with pytest.raises(UserError, match="tool"):
        franka.FrankaRig(sensor, 42)
    with pytest.raises(UserError, match="'no_such_tool': unknown; allowed tool objects"):
        franka.FrankaRig(sensor, "no_such_tool")
    with pytest.raises(UserError, match="grip_force_N"):
        franka.FrankaRig(sensor, box, grip_force_N=-1.0)
    with pytest.raises(UserError, match="object_position_mm"):
        franka.FrankaRig(sensor, box, object_position_mm=(1.0, 2.0))
    with pytest.raises(UserError, match="side="):
        franka.dataset_name(box, sensor, 0, "middle")
    with pytest.raises(UserError, match="missing key"):
        franka.labels_to_pose({"x_mm": 0.0})


def test_dataset_name_follows_fota_panda_folders():
    assert franka.dataset_name("key", "mini", 2, "left") == "key_Mini_Mini_init_pose_2_labeled_left"
    assert franka.dataset_name("box", "digit", 0, "right") == "box_Digit_Digit_init_pose_0_labeled_right"


def test_press_step_labels_the_pressed_pose(parts, box_steps):
    sensor, box, _ = parts
    rig, steps = box_steps
    step = steps[1]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small FFTs: extra intra-op threads only contend with other jobs on 2 cores
    try:
        sample = franka.press_step(sensor, step, np.random.default_rng(0))
    finally:
        torch.set_num_threads(threads)
    res = sample.result
    assert res.force_N == pytest.approx(step.force_N, rel=0.02) and res.contact_area_mm2 > 0
    assert sample.image.shape == (*sensor.image_size, 3) and sample.image.dtype == np.uint8
    # The label pose is the touch pose pushed probe_offset_mm further along -z of the sensor frame.
    T = franka.labels_to_pose(sample.labels)
    assert T[2, 3] == pytest.approx(step.T_sensor_object[2, 3] - res.probe_offset_mm, abs=1e-9)
    np.testing.assert_allclose(T[:3, :3], step.T_sensor_object[:3, :3], atol=1e-9)
    assert 0 < res.probe_offset_mm < sensor.gel.thickness_mm
    # ... and rasterising the object there gives the probe's final height field.
    again = heightfield(sensor.grid, box.mesh, T)
    finite = torch.isfinite(again)
    assert float((again[finite] - res.probe_z.cpu()[finite]).abs().max()) < 1e-3
    assert {"force_N", "contact_area_mm2", "depth_mm"} <= set(sample.labels)
    assert sample.labels["side"] == step.side and sample.labels["step"] == step.step


def test_first_touch_on_a_curved_gel(parts, robot):
    """A domed gel (paraboloid, R = 20 mm, round footprint): each finger stops where the object first meets
    the curved surface, and only cells on the gel footprint count."""
    sensor, _, screwdriver = parts
    g = sensor.grid
    yy, xx = torch.meshgrid(g.y, g.x, indexing="ij")
    mask = xx ** 2 + yy ** 2 < 6.5 ** 2
    surface = torch.where(mask, -(xx ** 2 + yy ** 2) / 40.0, torch.zeros_like(xx))
    grid = SimpleNamespace(ny=g.ny, nx=g.nx, dx_mm=g.dx_mm, x=g.x, y=g.y, surface_z=surface, gel_mask=mask,
                           active_xy_mm=g.active_xy_mm)
    dome = SimpleNamespace(name="dome_test", grid=grid, force_range_N=(0.3, 2.1))
    with franka.FrankaRig(dome, screwdriver, init_pose=0, seed=5, robot=robot) as rig:
        for s in rig.trajectory(0, 3):
            clearance = torch.where(mask, s.probe_z - surface, torch.tensor(float("inf")))
            assert float(clearance.min()) == pytest.approx(0.0, abs=1e-4)
            i, j = np.unravel_index(int(torch.argmin(clearance)), clearance.shape)
            assert bool(mask[i, j])
            # Off the footprint the object reaches lower (the handle is longer than the dome is wide):
            # had those cells counted, the finger would have stopped short of the gel.
            assert float((s.probe_z - surface)[~mask].min()) < -0.01


def test_ik_reaches_nearby_targets_within_tolerance(box_steps):
    rig, _ = box_steps
    rng = np.random.default_rng(11)
    for _ in range(10):
        target = rig.T_world_grasp @ rig.random_motion(rng)
        target_m = target.copy()
        target_m[:3, 3] /= 1000.0
        q, pos_err, rot_err, in_limits = rig.robot.solve_ik(target_m, rig.q_grasp)
        assert in_limits and pos_err < 1e-5 and rot_err < 1e-4
        rig.robot.set_joints(q)
        reached = rig.robot.link_pose(GRASP_LINK)
        assert np.linalg.norm(reached[:3, 3] - target_m[:3, 3]) == pytest.approx(pos_err, abs=1e-12)
