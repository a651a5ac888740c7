"""The Franka (7-DoF) data-collection protocol: a Panda grasps a fixed tool object between two fingertip
tactile sensors and explores it with small random 6-DoF motions, like FoTa's `panda_*` datasets.

One accepted step, as the real rig does it:
1. draw a random motion (translation uniform in ±translation_mm per axis, rotation vector uniform in
   ±rotation_deg per axis, both in the grasp frame, about the grasp centre) around the initial grasp. The
   default rotation range is wide (±15°) about the closing axis (grasp y = the sensors' z: the contact turns
   in the gel plane) and narrow (±3°) about the other two, which tilt the gel against the object: across a
   19 mm gel, 3° is 1 mm of height, about a press depth, so flat faces give full to partial contacts
   (at ±8° nearly every contact sat on a gel edge);
2. solve IK for the grasp-target link, starting from the initial grasp's joints;
   reject the step when the residual exceeds the tolerance or a joint leaves its limits ("unreachable");
3. with the fingers open, rasterise the object into each sensor's grid; reject when it lies over no gel
   footprint cell of one of the sensors ("no_contact"); each finger then closes along its sensor's z axis
   until the object touches the undeformed gel (fingers driven independently, as a grasp that centres itself on
   the object through the arm's compliance); reject when that needs more than the finger travel or the
   object already cuts into the open gel ("finger_travel");
4. emit one FrankaStep per side. The mechanics (`tacsim.press`) then pushes the object further in until
   the grip force is reached; `press_step` does that and moves the pose label by the same amount.

Pose labels (FoTa's `x_mm, y_mm, z_mm, quat_x, quat_y, quat_z, quat_w`): the pose of the *object frame*
(the tool mesh's own frame, mm) in *that side's sensor frame*, T_sensor_object = inv(T_world_sensor) ·
T_world_object; translation in mm, quaternion (x, y, z, w) with w ≥ 0. `labels_to_pose` inverts it, and
`FrankaRig.sensor_pose(joints, side)` recomputes T_world_sensor from the recorded joints, so
T_world_object = T_world_sensor · labels_to_pose(labels) round-trips.
"""
from dataclasses import dataclass, field

import numpy as np
import torch

from tacsim.errors import UserError
from tacsim.protocols.franka_robot import FINGER_TRAVEL_M, N_ARM, READY_Q, SIDES, PandaRobot, finger_T_sensor

# Initial grasp variants, in the tool's frame (tools.yaml: origin at the grasp point, jaws closing along y,
# fingers coming down from +z, the object along x): where along x the gel centres sit, and a pitch of the
# hand about the closing axis (which turns the contact in the gel plane).
INIT_POSES = {
    0: {"x_mm": 0.0, "pitch_deg": 0.0},
    1: {"x_mm": -10.0, "pitch_deg": 0.0},
    2: {"x_mm": 10.0, "pitch_deg": 0.0},
    3: {"x_mm": 0.0, "pitch_deg": 15.0},
}
# Where the clamp holds the tool's frame origin, in the robot base frame (mm), axes aligned with the base:
# in front of the robot, above the bench, well inside the Panda's reach for a top-down grasp.
OBJECT_POSITION_MM = (500.0, 0.0, 250.0)
# Keep the object at least this far below the gel centre's level under the palm (the palm's underside is
# 39 mm above the gel centre), over this half-width of the palm along the hand's x (palm: ±32 mm).
PALM_CLEARANCE_MM = 30.0
PALM_HALF_WIDTH_MM = 35.0
POSE_KEYS = ("x_mm", "y_mm", "z_mm", "quat_x", "quat_y", "quat_z", "quat_w")
ROTATION_DEG = (3.0, 15.0, 3.0)  # default exploration range about the grasp frame's x, y (closing), z
REJECT_REASONS = ("unreachable", "no_contact", "finger_travel")


@dataclass
class FrankaStep:
    """One side of one accepted exploration step. Poses are 4x4 float64 with translations in mm."""

    trajectory: int
    step: int
    side: str  # "left" | "right"
    T_sensor_object: np.ndarray  # object pose in this sensor's frame at first touch (undeformed gel)
    probe_z: object  # torch [ny, nx]: object underside height field in the sensor grid, at first touch
    force_N: float  # grip force the mechanics should reach
    labels: dict  # FoTa labels of T_sensor_object + obj_idx, obj_name, side, step, trajectory, init_pose
    joints: np.ndarray  # 7 arm angles (rad), then left and right finger openings (m), at first touch
    T_world_sensor: np.ndarray
    T_world_object: np.ndarray


@dataclass
class FrankaSample:
    """A pressed and rendered step: what goes into one shard sample."""

    image: np.ndarray  # uint8 [H, W, 3] RGB
    labels: dict
    result: object = field(repr=False)  # the PressResult


def pose_to_labels(T_sensor_object):
    """FoTa pose labels (mm, quaternion xyzw with w >= 0) of a 4x4 pose in mm."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(T_sensor_object[:3, :3]).as_quat()
    if q[3] < 0:
        q = -q  # q and -q are the same rotation: pick one so labels are unique
    t = T_sensor_object[:3, 3]
    return dict(zip(POSE_KEYS, (float(t[0]), float(t[1]), float(t[2]), *map(float, q))))


def labels_to_pose(labels):
    """The 4x4 pose (mm) the FoTa pose labels describe (inverse of pose_to_labels)."""
    from scipy.spatial.transform import Rotation

    missing = [k for k in POSE_KEYS if k not in labels]
    if missing:
        raise UserError(f"pose labels: missing key(s) {missing}; required: {list(POSE_KEYS)}")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([labels[k] for k in POSE_KEYS[3:]]).as_matrix()
    T[:3, 3] = [labels[k] for k in POSE_KEYS[:3]]
    return T


def object_in_sensor(T_world_sensor, T_world_object):
    """The object's pose in a sensor's frame (the pose the labels describe)."""
    return np.linalg.inv(T_world_sensor) @ T_world_object


def _display_name(sensor):
    name = sensor if isinstance(sensor, str) else sensor.name
    return name[:1].upper() + name[1:]


def dataset_name(tool, sensor, init_pose, side):
    """FoTa panda folder name: `<object>_<Sensor>_<Sensor>_init_pose_<k>_labeled_<left|right>`
    (both fingertips carry the same sensor type). tool/sensor: objects or their names."""
    if side not in SIDES:
        raise UserError(f"side={side!r}: allowed values are {list(SIDES)}")
    tool_name = tool if isinstance(tool, str) else tool.name
    s = _display_name(sensor)
    return f"{tool_name}_{s}_{s}_init_pose_{int(init_pose)}_labeled_{side}"


def press_step(sensor, step, rng, noise=True, jpeg_quality=None):
    """Press one step's object into the gel with its grip force, render the image, and return the labels
    at the pressed pose (the object pushed `probe_offset_mm` further along -z of the sensor frame) plus
    `force_N`, `contact_area_mm2`, `depth_mm`."""
    from tacsim import press
    from tacsim.limits import label_fields

    res = press(sensor, step.probe_z, force=step.force_N)
    T_pressed = step.T_sensor_object.copy()
    T_pressed[2, 3] -= res.probe_offset_mm
    labels = dict(step.labels)
    labels.update(pose_to_labels(T_pressed))
    labels.update(force_N=float(res.force_N), contact_area_mm2=float(res.contact_area_mm2),
                  depth_mm=float(res.depth_mm), **label_fields(sensor, res.depth_mm))
    image = sensor.render(res, rng=rng, noise=noise, jpeg_quality=jpeg_quality)
    return FrankaSample(image=image, labels=labels, result=res)


def _resolve_tool(tool):
    if isinstance(tool, str):
        from tacsim.probes import tool_objects

        tools = {t.name: t for t in tool_objects()}
        if tool not in tools:
            raise UserError(f"tool {tool!r}: unknown; allowed tool objects: {sorted(tools)}")
        return tools[tool]
    if not all(hasattr(tool, a) for a in ("name", "obj_idx", "mesh")):
        raise UserError(f"tool {tool!r}: expected a tool object name or a tacsim.probes Probe "
                        "(with .name, .obj_idx, .mesh)")
    return tool


def _per_axis(name, value):
    """One non-negative number for all three axes, or three of them -> float array [3]."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if arr is not None and arr.ndim == 0:
        arr = np.repeat(arr, 3)
    if arr is None or arr.shape != (3,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise UserError(f"{name}={value!r}: must be a number >= 0 or three of them (grasp-frame x, y, z)")
    return arr


def _resolve_sensor(sensor):
    if isinstance(sensor, str):
        from tacsim.sensors import load_sensor

        return load_sensor(sensor)
    return sensor


def _check_number(name, value, low, allow_equal=True):
    ok = isinstance(value, (int, float)) and np.isfinite(value) and (value >= low if allow_equal else value > low)
    if not ok:
        raise UserError(f"{name}={value!r}: must be a finite number {'>=' if allow_equal else '>'} {low}")


def _cross_section(mesh, x_mm):
    """(y range, z range) of the mesh's section by the plane x = x_mm, or None where it has none."""
    import trimesh

    seg = trimesh.intersections.mesh_plane(mesh, [1.0, 0.0, 0.0], [x_mm, 0.0, 0.0])
    if len(seg) == 0:
        return None
    pts = seg.reshape(-1, 3)
    return (pts[:, 1].min(), pts[:, 1].max()), (pts[:, 2].min(), pts[:, 2].max())


def _rot_y(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


class FrankaRig:
    """A Panda with two fingertip sensors grasping one fixed tool object at one initial grasp pose.

    sensor: a Sensor or its name; tool: a tacsim.probes tool Probe or its name; init_pose: a key of
    INIT_POSES; grip_force_N: the force each finger presses with (None: drawn per trajectory uniformly from
    the sensor's force_range_N); seed: with the trajectory id, seeds each trajectory's random motions, so a
    trajectory is the same whatever order or process generates it. translation_mm / rotation_deg: the
    exploration range, one number for all axes or three for the grasp frame's x (along the object),
    y (closing axis), z (approach); standoff_mm: how far the gel stands proud of the finger pad;
    max_ik_error_mm / _deg: the IK residual above which a pose counts as unreachable; object_position_mm:
    where the tool's frame origin is clamped (robot base frame); robot: a PandaRobot with the same standoff
    to reuse (loading the URDF takes ~0.4 s; the rig then does not close it).
    """

    def __init__(self, sensor, tool, init_pose=0, grip_force_N=None, seed=0, translation_mm=3.0,
                 rotation_deg=ROTATION_DEG, standoff_mm=0.0, max_ik_error_mm=0.1, max_ik_error_deg=0.1,
                 object_position_mm=OBJECT_POSITION_MM, max_attempts_per_step=50, robot=None):
        if init_pose not in INIT_POSES:
            raise UserError(f"init_pose={init_pose!r}: allowed values are {sorted(INIT_POSES)}")
        self.sensor = _resolve_sensor(sensor)
        self.tool = _resolve_tool(tool)
        if grip_force_N is not None:
            _check_number("grip_force_N", grip_force_N, 0.0, allow_equal=False)
        self.translation_mm = _per_axis("translation_mm", translation_mm)
        self.rotation_deg = _per_axis("rotation_deg", rotation_deg)
        for name, value in (("standoff_mm", standoff_mm), ("max_ik_error_mm", max_ik_error_mm),
                            ("max_ik_error_deg", max_ik_error_deg)):
            _check_number(name, value, 0.0)
        position = np.asarray(object_position_mm, dtype=float) if np.size(object_position_mm) == 3 else None
        if position is None or not np.all(np.isfinite(position)):
            raise UserError(f"object_position_mm={object_position_mm!r}: must be 3 finite numbers (x, y, z in mm)")
        if not isinstance(seed, (int, np.integer)) or seed < 0:
            raise UserError(f"seed={seed!r}: must be an integer >= 0")
        self.init_pose = int(init_pose)
        self.grip_force_N = grip_force_N
        self.seed = int(seed)
        self.standoff_mm = float(standoff_mm)
        self.max_ik_error_mm = float(max_ik_error_mm)
        self.max_ik_error_rad = np.deg2rad(float(max_ik_error_deg))
        self.max_attempts_per_step = int(max_attempts_per_step)
        self.stats = {"accepted": 0, **{r: 0 for r in REJECT_REASONS}}

        grid = self.sensor.grid
        # The undeformed gel surface, -inf off the gel footprint: probe_z - this is the clearance over the
        # gel and +inf elsewhere (probe_z is never -inf), so one subtraction and a min give the first touch.
        self._gel_floor = torch.where(grid.gel_mask.bool(), grid.surface_z,
                                      torch.full_like(grid.surface_z, -float("inf")))
        self._own_robot = robot is None
        self.robot = PandaRobot(standoff_m=self.standoff_mm / 1000.0) if robot is None else robot
        if not self._own_robot and abs(robot.standoff_m - self.standoff_mm / 1000.0) > 1e-12:
            raise UserError(f"robot: built with standoff {robot.standoff_m * 1000} mm, "
                            f"the rig wants standoff_mm={self.standoff_mm}")
        self.T_world_object = np.eye(4)  # the tool's frame, axes aligned with the robot base
        self.T_world_object[:3, 3] = position
        self.T_world_grasp = self._initial_grasp(INIT_POSES[self.init_pose])
        self.q_grasp = None
        reason, _ = self.grasp_at(self.T_world_grasp, q_seed=np.array(READY_Q + (FINGER_TRAVEL_M,) * 2))
        if reason is not None:
            raise UserError(f"tool {self.tool.name!r} with sensor {self.sensor.name!r}: init_pose {self.init_pose} "
                            f"gives no feasible grasp ({reason}); try another init_pose")
        self.q_grasp = self.robot.joints()
        self.q_grasp[N_ARM:] = FINGER_TRAVEL_M

    def _initial_grasp(self, variant):
        """T_world_grasp (mm) of the grasp-target link for an INIT_POSES variant: fingers coming down from
        the tool's +z, closing along its y, gel centres at the wanted x (or the nearest x that cuts the
        object, e.g. past a wrench's ring), raised if the object would otherwise reach the palm."""
        mesh = self.tool.mesh
        (x0, _, _), (x1, _, _) = mesh.bounds
        want = variant["x_mm"]
        for x in [want] + sorted(np.linspace(x0, x1, 41)[1:-1], key=lambda v: abs(v - want)):
            section = _cross_section(mesh, x)
            if section is not None:
                break
        else:
            raise UserError(f"tool {self.tool.name!r}: its mesh has no cross-section along x (degenerate mesh?)")
        (y0, y1), (z0, z1) = section
        centre = np.array([x, (y0 + y1) / 2.0, 0.0 if z0 <= 0.0 <= z1 else (z0 + z1) / 2.0])
        # Hand axes in the tool frame: z (approach) down, y (towards the left finger) along -y, x = y × z;
        # then the variant's pitch about the closing axis.
        T = np.eye(4)
        T[:3, :3] = np.diag([1.0, -1.0, -1.0]) @ _rot_y(np.deg2rad(variant["pitch_deg"]))
        T[:3, 3] = centre
        # Palm clearance: the object's highest point (most negative hand z) within the palm's width along the
        # hand's x (the slab is cut out of the mesh, so long faces spanning it count too).
        slab = mesh.copy()
        slab.apply_transform(np.linalg.inv(T))  # into the grasp frame
        for sign in (1.0, -1.0):
            if len(slab.faces):
                slab = slab.slice_plane([-sign * PALM_HALF_WIDTH_MM, 0.0, 0.0], [sign, 0.0, 0.0])
        if len(slab.faces):
            raise_by = -PALM_CLEARANCE_MM - slab.vertices[:, 2].min()
            if raise_by > 0:
                T[:3, 3] -= raise_by * T[:3, 2]  # back off along the approach axis
        return self.T_world_object @ T

    def sensor_pose(self, joints, side):
        """T_world_sensor (mm) of one side for recorded joints (forward kinematics in pybullet)."""
        self.robot.set_joints(joints)
        T = self.robot.sensor_pose(side)
        T[:3, 3] *= 1000.0
        return T

    def _heightfield(self, T_sensor_object):
        from tacsim.probes.raster import heightfield

        return heightfield(self.sensor.grid, self.tool.mesh, T_sensor_object)

    def _gap(self, probe_z):
        """Smallest clearance (mm) between the object underside and the undeformed gel over the gel footprint
        (+inf where the object is over no gel cell)."""
        if probe_z.is_cpu:
            # numpy views: single-threaded. torch's intra-op threads on these small arrays measured 24 ms
            # per subtract+min (vs 0.1 ms) when other processes kept the 2 cores busy.
            return float(np.min(probe_z.numpy() - self._gel_floor.numpy()))
        return float(torch.sub(probe_z, self._gel_floor).min())

    @staticmethod
    def _shift(probe_z, dz):
        """probe_z + dz, in place (the raster's output is ours to modify); numpy on CPU, as in _gap."""
        if probe_z.is_cpu:
            arr = probe_z.numpy()
            np.add(arr, np.float32(dz), out=arr)
        else:
            probe_z.add_(dz)
        return probe_z

    def grasp_at(self, T_world_grasp, q_seed=None):
        """Try to grasp with the grasp-target link at T_world_grasp (mm). Returns (None, per-side data) for an
        accepted pose or (reason, None) with reason in REJECT_REASONS; counts it in self.stats."""
        T_m = T_world_grasp.copy()
        T_m[:3, 3] /= 1000.0
        q, pos_err_m, rot_err, in_limits = self.robot.solve_ik(T_m, self.q_grasp if q_seed is None else q_seed)
        if not in_limits or pos_err_m * 1000.0 > self.max_ik_error_mm or rot_err > self.max_ik_error_rad:
            return self._reject("unreachable")
        q[N_ARM:] = FINGER_TRAVEL_M
        per_side = {}
        for k, side in enumerate(SIDES):
            T_ws_open = self.sensor_pose(q, side)
            T_so_open = object_in_sensor(T_ws_open, self.T_world_object)
            probe_z = self._heightfield(T_so_open)
            gap = self._gap(probe_z)
            if not np.isfinite(gap):
                return self._reject("no_contact")
            if gap < 0.0 or gap > FINGER_TRAVEL_M * 1000.0:
                return self._reject("finger_travel")
            # Closing the finger by `gap` moves the sensor along its own +z: the object shifts by -gap.
            q[N_ARM + k] = FINGER_TRAVEL_M - gap / 1000.0
            per_side[side] = self._shift(probe_z, -gap)
        self.robot.set_joints(q)
        out = {}
        for side in SIDES:
            T_ws = self.sensor_pose(q, side)
            out[side] = (T_ws, object_in_sensor(T_ws, self.T_world_object), per_side[side])
        self.stats["accepted"] += 1
        return None, (q.copy(), out)

    def _reject(self, reason):
        self.stats[reason] += 1
        return reason, None

    def random_motion(self, rng):
        """A random rigid motion (4x4, mm) in the grasp frame: the exploration step."""
        from scipy.spatial.transform import Rotation

        delta = np.eye(4)
        rotation_rad = np.deg2rad(self.rotation_deg)
        delta[:3, :3] = Rotation.from_rotvec(rng.uniform(-rotation_rad, rotation_rad, 3)).as_matrix()
        delta[:3, 3] = rng.uniform(-self.translation_mm, self.translation_mm, 3)
        return delta

    def trajectory(self, traj_id, n_steps):
        """Yield 2·n_steps FrankaSteps (left then right for each accepted step), steps numbered 0..n_steps-1."""
        if not isinstance(traj_id, (int, np.integer)) or traj_id < 0:
            raise UserError(f"trajectory id {traj_id!r}: must be an integer >= 0")
        if not isinstance(n_steps, (int, np.integer)) or n_steps <= 0:
            raise UserError(f"n_steps={n_steps!r}: must be an integer > 0")
        obj_idx = -1 if self.tool.obj_idx is None else int(self.tool.obj_idx)  # user meshes have none
        rng = np.random.default_rng([self.seed, obj_idx + 1, self.init_pose, int(traj_id)])
        if self.grip_force_N is None:
            lo, hi = self.sensor.force_range_N
            force = float(rng.uniform(lo, hi))
        else:
            force = float(self.grip_force_N)
        base = {"obj_idx": obj_idx, "obj_name": self.tool.name, "trajectory": int(traj_id),
                "init_pose": self.init_pose}
        for step in range(n_steps):
            for _ in range(self.max_attempts_per_step):
                reason, accepted = self.grasp_at(self.T_world_grasp @ self.random_motion(rng))
                if reason is None:
                    break
            else:
                raise UserError(
                    f"tool {self.tool.name!r}, init_pose {self.init_pose}: {self.max_attempts_per_step} random "
                    f"motions in a row were rejected (counts so far: {self.stats}); lower translation_mm="
                    f"{self.translation_mm.tolist()} / rotation_deg={self.rotation_deg.tolist()} or relax the IK "
                    "tolerance")
            q, per_side = accepted
            for side in SIDES:
                T_ws, T_so, probe_z = per_side[side]
                labels = {**pose_to_labels(T_so), **base, "side": side, "step": step}
                yield FrankaStep(trajectory=int(traj_id), step=step, side=side, T_sensor_object=T_so,
                                 probe_z=probe_z, force_N=force, labels=labels, joints=q,
                                 T_world_sensor=T_ws, T_world_object=self.T_world_object.copy())

    def metadata(self):
        """Protocol parameters to store beside the dataset (everything needed to recompute the labels)."""
        return {
            "protocol": "franka", "robot": "franka_panda/panda.urdf (pybullet_data)",
            "tool": self.tool.name, "obj_idx": self.tool.obj_idx, "sensor": self.sensor.name,
            "init_pose": self.init_pose, "init_pose_variant": INIT_POSES[self.init_pose],
            "grip_force_N": self.grip_force_N, "seed": self.seed, "translation_mm": self.translation_mm.tolist(),
            "rotation_deg": self.rotation_deg.tolist(), "standoff_mm": self.standoff_mm,
            "max_ik_error_mm": self.max_ik_error_mm, "max_ik_error_deg": float(np.rad2deg(self.max_ik_error_rad)),
            "T_world_object_mm": self.T_world_object.tolist(), "T_world_grasp_mm": self.T_world_grasp.tolist(),
            "grasp_joints": self.q_grasp.tolist(), "pose_label": "object frame in the sensor frame, mm, quat xyzw",
            "finger_T_sensor_m": {s: finger_T_sensor(s, self.standoff_mm / 1000.0).tolist() for s in SIDES},
        }

    def close(self):
        if self._own_robot:
            self.robot.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
