"""The Franka Panda in pybullet (DIRECT mode, headless) with a tactile sensor link on each fingertip.

pybullet_data's `franka_panda/panda.urdf` has no sensor links, so we write a derived URDF (mesh paths made
absolute, two fixed links added) into a private folder of this process (mode 0700, removed at exit) and load
that: a file in a shared temp dir could be swapped by another user and would silently change the labels. Everything here is kinematics: forward
kinematics for the sensor frames and pybullet's damped-least-squares IK; no dynamics are stepped.

Sensor mounting (the fixed transform finger link -> sensor frame, identical on both fingers up to the
gripper's 180° symmetry about the hand z axis):
- origin on the finger's inner pad face, `PAD_CENTRE_Z_M` = 46.6 mm along the finger (so with the fingers'
  joint origin at hand z = 58.4 mm the gel centre sits at hand z = 105 mm, the URDF's `panda_grasptarget`),
  moved `standoff` towards the object (how far the gel surface stands proud of the pad face);
- axes (ARCHITECTURE.md sensor frame): z out of the gel towards the object, i.e. along the finger's closing
  direction (-y of the left finger link, +y of the right finger link), so the two sensors face each other;
  y (image down) points back along the finger towards the palm (-z of the finger link); x = y × z
  (-x of the left finger link, +x of the right one).
"""
import atexit
import hashlib
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

PANDA_URDF = "franka_panda/panda.urdf"
SIDES = ("left", "right")
FINGER_LINKS = {"left": "panda_leftfinger", "right": "panda_rightfinger"}
SENSOR_LINKS = {"left": "panda_left_sensor", "right": "panda_right_sensor"}
GRASP_LINK = "panda_grasptarget"
N_ARM = 7
FINGER_TRAVEL_M = 0.04  # each finger's prismatic joint range is [0, 0.04] m (0 = closed on the centre line)
PAD_CENTRE_Z_M = 0.0466  # gel centre along the finger link's z (pad face spans z = 35..54 mm)
# The Panda's usual "ready" posture; the grasp IK starts from it and uses it as the null-space rest pose.
READY_Q = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)

# Rotation finger link -> sensor frame (columns: the sensor's x, y, z axes in finger-link coordinates).
_R_FINGER_SENSOR = {
    "left": np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, -1.0, 0.0]]),
    "right": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
}


def finger_T_sensor(side, standoff_m=0.0):
    """The fixed 4x4 transform (metres) from the finger link frame to that fingertip's sensor frame."""
    T = np.eye(4)
    T[:3, :3] = _R_FINGER_SENSOR[side]
    toward_object = -1.0 if side == "left" else 1.0  # finger-link y of the closing direction
    T[:3, 3] = (0.0, toward_object * standoff_m, PAD_CENTRE_Z_M)
    return T


def _rpy(R):
    """URDF roll-pitch-yaw (fixed-axis x, then y, then z: R = Rz·Ry·Rx) of a rotation matrix."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_euler("xyz")


def derived_urdf(standoff_m=0.0):
    """Path of the Panda URDF with the two sensor links added (written once per standoff, atomically)."""
    import pybullet_data

    src = Path(pybullet_data.getDataPath()) / PANDA_URDF
    text = src.read_text()
    # The temp copy no longer sits beside the meshes: make their paths absolute.
    text = text.replace('filename="package://meshes/', f'filename="{src.parent / "meshes"}/')
    links = []
    for side in SIDES:
        T = finger_T_sensor(side, standoff_m)
        r, p, y = _rpy(T[:3, :3])
        links.append(
            f'  <link name="{SENSOR_LINKS[side]}"><inertial><mass value="0.0"/>'
            f'<inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>\n'
            f'  <joint name="{SENSOR_LINKS[side]}_joint" type="fixed">'
            f'<parent link="{FINGER_LINKS[side]}"/><child link="{SENSOR_LINKS[side]}"/>'
            f'<origin rpy="{r:.12f} {p:.12f} {y:.12f}" xyz="{T[0, 3]:.9f} {T[1, 3]:.9f} {T[2, 3]:.9f}"/></joint>\n')
    text = text.replace("</robot>", "".join(links) + "</robot>")
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    path = _private_dir() / f"panda-{digest}.urdf"
    data = text.encode()
    if not (path.is_file() and not path.is_symlink() and path.read_bytes() == data):  # verify, else (re)write
        path.unlink(missing_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
    return path


_private = {}


def _private_dir():
    """This process's own folder for derived files (mkdtemp: mode 0700, unpredictable name), removed at exit."""
    if _private.get("pid") != os.getpid():  # a forked child makes its own
        _private.update(pid=os.getpid(), dir=Path(tempfile.mkdtemp(prefix="tacsim-panda-")))
        atexit.register(_remove_private, os.getpid(), _private["dir"])
    return _private["dir"]


def _remove_private(pid, folder):
    if os.getpid() == pid:  # not from a forked child that inherited the handler
        shutil.rmtree(folder, ignore_errors=True)


def _pose_matrix(pos, quat_xyzw):
    import pybullet as p

    T = np.eye(4)
    T[:3, :3] = np.array(p.getMatrixFromQuaternion(quat_xyzw)).reshape(3, 3)
    T[:3, 3] = pos
    return T


def _quat_xyzw(R):
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat()


def rotation_angle(R_a, R_b):
    """Angle (radians) of the rotation taking R_a to R_b."""
    c = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


class PandaRobot:
    """One pybullet DIRECT client holding the Panda with fingertip sensor links. Poses in metres here."""

    def __init__(self, standoff_m=0.0):
        import pybullet as p

        self._p = p
        self.standoff_m = float(standoff_m)
        self.client = p.connect(p.DIRECT)
        self.body = p.loadURDF(str(derived_urdf(standoff_m)), useFixedBase=True, physicsClientId=self.client)
        self.link = {}
        self.movable = []  # joint indices pybullet's IK reports, in order
        lower, upper = [], []
        for j in range(p.getNumJoints(self.body, physicsClientId=self.client)):
            info = p.getJointInfo(self.body, j, physicsClientId=self.client)
            self.link[info[12].decode()] = j
            if info[2] != p.JOINT_FIXED:
                self.movable.append(j)
                lower.append(info[8])
                upper.append(info[9])
        self.lower = np.array(lower)
        self.upper = np.array(upper)
        self.finger_joint = {side: self.movable[N_ARM + k] for k, side in enumerate(SIDES)}
        self.set_joints(np.array(READY_Q + (FINGER_TRAVEL_M, FINGER_TRAVEL_M)))

    def set_joints(self, q):
        """q: 7 arm angles (rad) then the left and right finger openings (m)."""
        for j, v in zip(self.movable, q):
            self._p.resetJointState(self.body, j, float(v), physicsClientId=self.client)

    def joints(self):
        return np.array([self._p.getJointState(self.body, j, physicsClientId=self.client)[0] for j in self.movable])

    def link_pose(self, name):
        """World pose (4x4, metres) of a link's URDF frame (not its inertial frame)."""
        s = self._p.getLinkState(self.body, self.link[name], computeForwardKinematics=True,
                                 physicsClientId=self.client)
        return _pose_matrix(s[4], s[5])

    def sensor_pose(self, side):
        return self.link_pose(SENSOR_LINKS[side])

    def solve_ik(self, T_world_grasp, q_seed, rounds=6, tol_m=1e-5, tol_rad=1e-4):
        """Arm joints putting the grasp-target link at T_world_grasp, starting from q_seed.

        pybullet's IK is a damped-least-squares solve from the current state (null-space form, which keeps
        the joints inside their limits, pulled towards the rest pose). One call stalls ~1 mm short when the
        rest pose stays at the seed; restarting from its own answer, with that answer as the rest pose,
        converges to < 1 µm in 2-3 rounds. Returns (q9, position error m, rotation error rad, in limits).
        """
        p = self._p
        pos = T_world_grasp[:3, 3].tolist()
        quat = _quat_xyzw(T_world_grasp[:3, :3]).tolist()
        q = np.array(q_seed, dtype=float)
        self.set_joints(q)
        ranges = (self.upper - self.lower).tolist()
        pos_err = rot_err = np.inf
        for _ in range(rounds):
            sol = p.calculateInverseKinematics(
                self.body, self.link[GRASP_LINK], pos, quat, lowerLimits=self.lower.tolist(),
                upperLimits=self.upper.tolist(), jointRanges=ranges, restPoses=q.tolist(),
                maxNumIterations=50, residualThreshold=1e-7, physicsClientId=self.client)
            q[:N_ARM] = sol[:N_ARM]
            self.set_joints(q)
            T = self.link_pose(GRASP_LINK)
            pos_err = float(np.linalg.norm(T[:3, 3] - T_world_grasp[:3, 3]))
            rot_err = rotation_angle(T[:3, :3], T_world_grasp[:3, :3])
            if pos_err < tol_m and rot_err < tol_rad:
                break
        arm = q[:N_ARM]
        in_limits = bool(np.all(arm >= self.lower[:N_ARM] - 1e-9) and np.all(arm <= self.upper[:N_ARM] + 1e-9))
        return q, pos_err, rot_err, in_limits

    def close(self):
        if self.client is not None:
            try:
                self._p.disconnect(physicsClientId=self.client)
            except Exception:  # already gone (interpreter shutdown)
                pass
            self.client = None

    def __del__(self):
        self.close()
