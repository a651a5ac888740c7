"""The T3 paper's insertion experiment (section 5.3) in simulation: a Panda with a tactile sensor on each
fingertip holds an electronic part and inserts its pins into a board's holes.

What is simulated, and how:
- the robot: the pybullet Panda of the Franka protocol (`tacsim.protocols.franka`), top-down, its fingertip sensor
  frames from forward kinematics of the IK solution for each hand pose, the fingers closing on the part until the
  gels touch it (`FrankaRig.grasp_at`);
- the parts (`PARTS`): a 3-pin toggle switch, a 12-pin double-stack USB port and a 17-pin VGA connector as
  parametric boxes with cylindrical pins, each with a raised grip pad on the two faces the gels hold (what the
  gels see of the part: its print moves with the part's pose in the hand);
- pins and board: quasi-static rigid contact with the hand held by a spring (the arm's Cartesian impedance in
  series with the two gels' tangential stiffness, measured on the grasp by a sheared press). A pin lands in its
  hole only when its centre is within the radial clearance; otherwise the pins rest on the board top, and the
  part sticks or slides on it by Coulomb friction (it jams: pushing harder only loads the grasp). Inserted pins
  slide against their holes' friction (a press-fit post more than a signal pin) and the hole walls stop lateral
  motion (their normal force adds wall friction). A load beyond the grip's friction capacity (2·mu·grip force)
  slips the part in the hand: its in-hand pose changes, as a real grasp does under a jam;
- the tactile frames: each side's gel pressed by the part's grip pad at the part's in-hand pose, moved by the
  gels' deflection under the contact load, with the grip force plus half the closing-axis load, through
  tacsim's mechanics (`tacsim.press`) and optics (`Sensor.render`): the in-hand offset moves the print, a jam
  drags it (and, past the grip's friction, slips the part for good);
- the side camera: pybullet's renderer (robot, part, board) from the side.

Frames and units: world = the robot base frame, mm (pybullet works in metres inside `PandaRobot`); the part frame
has its axes along the world's (x along the part, y the gripper's closing axis, z up) and its origin at the grip
pads' centre, where the hand holds it when the in-hand offset is zero. The paper randomises the part's in-hand
pose and the gripper's start (zero-mean normal, 1 mm std, 3-D): the start here in 3-D; the in-hand offset along
the part (x) and the approach (z), the Franka hand's coupled fingers centring the part along their closing axis.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tacsim.errors import BeyondGelError, UserError

CLEARANCE_MM = 0.4          # paper: 0.4 mm between pins and holes (here: hole diameter minus pin diameter)
BOARD_THICKNESS_MM = 1.6    # a standard PCB: a seated part's pins pass through it
PIN_LENGTH_MM = 3.0         # below the part's body
SEATED_MM = BOARD_THICKNESS_MM  # success: pins inserted this deep (through the board)
START_HEIGHT_MM = 3.0       # pin tips above the board at the nominal start
MAX_STEP_MM = 1.0           # per axis and policy step (the paper's policy runs at ~2 Hz)
MAX_STEPS = 30              # the paper's episode limit
OFFSET_STD_MM = 1.0         # the paper's randomisation of the in-hand pose and the gripper start
ARM_STIFFNESS_N_PER_MM = 2.0  # Cartesian impedance of the arm (2000 N/m, a Franka impedance controller's range)
BOARD_FRICTION = 0.3        # pin tips on the board top
WALL_FRICTION = 0.3         # pins on the hole walls
GRIP_FORCE_N = 2.0          # per finger (the Wedge's gantry force range is 0.3-2.1 N)
SHEAR_PROBE_MM = 0.05       # the sheared press that measures a grasp's tangential stiffness
PART_POSITION_MM = (500.0, 0.0, 250.0)   # the part's nominal start (robot base frame), as the Franka protocol's
STATE_KEYS = ("hand_x_mm", "hand_y_mm", "hand_z_mm", "finger_opening_mm")


@dataclass(frozen=True)
class Pin:
    x_mm: float
    y_mm: float
    diameter_mm: float
    friction_N: float        # sliding friction in its hole (signal pin: light; press-fit post: heavy)


@dataclass(frozen=True)
class Part:
    name: str
    body_mm: tuple           # (length x, thickness y between the grip faces, height z)
    bottom_mm: float         # body's bottom face below the part origin (the grip pads' centre)
    pins: tuple
    pad_mm: tuple = (10.0, 6.0, 1.0)   # grip pad: length x, height z, how far it stands proud of the face

    @property
    def tip_z_mm(self) -> float:
        """The pin tips' height in the part frame."""
        return -self.bottom_mm - PIN_LENGTH_MM

    @property
    def friction_N(self) -> float:
        return float(sum(p.friction_N for p in self.pins))

    def grip_mesh(self):
        """Body and the two grip pads (trimesh, part frame): what the gels can touch (the pins never reach them)."""
        import trimesh

        L, W, H = self.body_mm
        pl, ph, proud = self.pad_mm
        body = trimesh.creation.box(extents=(L, W, H))
        body.apply_translation((0.0, 0.0, H / 2.0 - self.bottom_mm))
        pads = []
        for sign in (1.0, -1.0):
            pad = trimesh.creation.box(extents=(pl, proud, ph))
            pad.apply_translation((0.0, sign * (W + proud) / 2.0, 0.0))
            pads.append(pad)
        return trimesh.util.concatenate([body, *pads])

    def full_mesh(self):
        """Grip mesh plus the pins (for the camera)."""
        import trimesh

        pins = []
        for p in self.pins:
            c = trimesh.creation.cylinder(radius=p.diameter_mm / 2.0, height=PIN_LENGTH_MM, sections=12)
            c.apply_translation((p.x_mm, p.y_mm, -self.bottom_mm - PIN_LENGTH_MM / 2.0))
            pins.append(c)
        return trimesh.util.concatenate([self.grip_mesh(), *pins])


def _row(n, pitch, y, diameter, friction, x0=0.0):
    return tuple(Pin(x0 + (k - (n - 1) / 2.0) * pitch, y, diameter, friction) for k in range(n))


# Dimensions after common parts (estimates): a PCB toggle switch (3 pins, 4.7 mm pitch), a double-stack USB-A
# port (2 x 4 signal pins, 4 press-fit shell pins), a VGA DE-15 (15 signal pins in three staggered rows, 2 mounting
# posts). More pins: more sliding friction to push through, more load on the grasp.
PARTS = {
    "toggle": Part("toggle", (12.0, 8.0, 10.0), 5.0, _row(3, 4.7, 0.0, 1.0, 0.05)),
    "usb": Part("usb", (14.0, 12.0, 12.0), 6.0,
                _row(4, 2.0, -1.5, 0.9, 0.05) + _row(4, 2.0, 1.5, 0.9, 0.05)
                + tuple(Pin(sx * 6.0, sy * 4.0, 2.0, 0.5) for sx in (-1, 1) for sy in (-1, 1))),
    "vga": Part("vga", (31.0, 10.0, 12.0), 6.0,
                _row(5, 2.29, -1.98, 0.8, 0.05, 1.14) + _row(5, 2.29, 0.0, 0.8, 0.05)
                + _row(5, 2.29, 1.98, 0.8, 0.05, -1.14) + tuple(Pin(sx * 12.5, 0.0, 3.1, 0.8) for sx in (-1, 1))),
}


def resolve_part(part) -> Part:
    if isinstance(part, Part):
        return part
    if part not in PARTS:
        raise UserError(f"part {part!r}: unknown; allowed: {sorted(PARTS)}")
    return PARTS[part]


@dataclass
class Contact:
    """The quasi-static contact of one step."""
    position_mm: np.ndarray   # the part's origin (world)
    force_N: np.ndarray       # the board's force on the part (world)
    depth_mm: float           # how deep the pins are in their holes (0: not inserted)
    state: str                # free | blocked (pins on the board top) | inserted | seated


@dataclass
class InsertionState:
    hand_cmd_mm: np.ndarray   # commanded hand position (the grasp-target link, world)
    offset_mm: np.ndarray     # the part origin relative to the hand, unloaded (world axes)
    contact: Contact
    step: int = 0
    slipped_mm: float = 0.0   # in-hand slip so far
    lost: bool = False        # the part slid out of the grasp


def clamp_to_disc(v: np.ndarray, radius: float) -> np.ndarray:
    """v, or v pulled back onto the disc of that radius (the hole walls)."""
    n = float(np.hypot(*v))
    return v * (radius / n) if n > radius else v


class PinBoardContact:
    """Pins of one part against a board with its holes (quasi-static; see the module docstring).

    The holes' pattern is the pins' (translation only: one lateral error e for every pin), at `hole_xy_mm`,
    the board's top at `board_z_mm`. K: the spring between the commanded hand and the part (N/mm)."""

    def __init__(self, part: Part, hole_xy_mm, board_z_mm: float, clearance_mm: float = CLEARANCE_MM):
        if not (np.isfinite(clearance_mm) and clearance_mm >= 0.0):
            raise UserError(f"clearance_mm={clearance_mm!r}: must be a number >= 0")
        self.part = part
        self.hole = np.asarray(hole_xy_mm, dtype=float)
        self.board_z = float(board_z_mm)
        self.radial = clearance_mm / 2.0     # a pin centred in its hole has this much room each way

    def tip_height(self, z: float) -> float:
        """Pin tips above the board top for the part origin at height z (negative: in the holes)."""
        return z + self.part.tip_z_mm - self.board_z

    def solve(self, free: np.ndarray, prev: Contact, K: float) -> Contact:
        """The part's position and the board's force on it for the spring's free position `free` (where the part
        would be without contact), from the previous step's contact (friction sticks where it was)."""
        z_top = self.board_z - self.part.tip_z_mm       # origin height with the tips on the board top
        e_free = free[:2] - self.hole
        if prev.depth_mm <= 0.0:
            if free[2] >= z_top:
                return Contact(free.copy(), np.zeros(3), 0.0, "free")
            e_prev = prev.position_mm[:2] - self.hole
            if np.hypot(*e_prev) >= self.radial and np.hypot(*e_free) >= self.radial:   # (zero clearance: never in)
                # on the board top: the push is the normal force; the tips stick or slide by Coulomb friction
                fz = K * (z_top - free[2])
                pull = K * (e_free - e_prev)
                if np.hypot(*pull) <= BOARD_FRICTION * fz:
                    e, f_lat = e_prev, -pull
                else:
                    d = pull / np.hypot(*pull)
                    e = e_free - BOARD_FRICTION * fz * d / K
                    f_lat = -BOARD_FRICTION * fz * d
                if np.hypot(*e) >= self.radial:
                    return Contact(np.array([*(self.hole + e), z_top]), np.array([*f_lat, fz]), 0.0, "blocked")
            # over the holes: the pins enter, starting from the board top
            prev = Contact(np.array([*free[:2], z_top]), np.zeros(3), 1e-9, "inserted")
        # in the holes: the walls bound the lateral error; the pins slide against their friction
        e = clamp_to_disc(e_free, self.radial)
        f_lat = K * (e - e_free)
        friction = self.part.friction_N + WALL_FRICTION * float(np.hypot(*f_lat))
        s = K * (free[2] - prev.position_mm[2])          # the spring's pull along z (negative: down)
        if abs(s) <= friction:
            z, fz = prev.position_mm[2], -s
        else:
            z = free[2] - np.sign(s) * friction / K
            fz = -np.sign(s) * friction
        z_seat = z_top - PIN_LENGTH_MM                   # the body's bottom on the board
        state = "inserted"
        if z <= z_seat:
            z, fz, state = z_seat, K * (z_seat - free[2]), "seated"
        if z > z_top:                                    # pulled out
            return Contact(free.copy(), np.zeros(3), 0.0, "free")
        return Contact(np.array([*(self.hole + e), z]), np.array([*f_lat, fz]), float(z_top - z), state)


def _truncated_normal(rng, std, size, limit=2.0):
    """Zero-mean normal draws, redrawn beyond `limit` std (so a start never puts the pins below the board)."""
    out = rng.normal(0.0, std, size)
    while np.any(bad := np.abs(out) > limit * std):
        out[bad] = rng.normal(0.0, std, int(bad.sum()))
    return out


class InsertionEnv:
    """One part, one sensor type on both fingertips, episodes drawn by (seed, episode).

    reset(episode) -> observation; step(action_mm) -> (observation, done, info). An observation: `state`
    (STATE_KEYS: the hand's measured position relative to the holes, mm, and the finger opening), `camera`
    (uint8 [camera_px, camera_px, 3]) and `tactile` ({"left", "right"}: uint8 frames of the sensor). An action:
    the hand's move (mm, world x, y, z), clipped to +-MAX_STEP_MM per axis. tactile=False / camera_px=0 skip those
    renders (the expert's demonstrations still need them; a scripted check may not); max_steps: the episode
    limit (default MAX_STEPS, the paper's)."""

    def __init__(self, part="toggle", sensor="wedge", clearance_mm=CLEARANCE_MM, grip_force_N=GRIP_FORCE_N,
                 camera_px=96, tactile=True, seed=0, noise=True, max_steps=None):
        from tacsim.probes.probe import Probe
        from tacsim.protocols.franka import FrankaRig

        self.part = resolve_part(part)
        if not (isinstance(camera_px, int) and 0 <= camera_px <= 512):
            raise UserError(f"camera_px={camera_px!r}: must be an integer in 0..512 (0: no camera)")
        if not (isinstance(seed, (int, np.integer)) and seed >= 0):
            raise UserError(f"seed={seed!r}: must be an integer >= 0")
        probe = Probe(name=self.part.name, obj_idx=None, mesh=self.part.grip_mesh(), kind="tool",
                      description=f"insertion part {self.part.name} (grip mesh)")
        self.rig = FrankaRig(sensor, probe, grip_force_N=grip_force_N, object_position_mm=PART_POSITION_MM)
        self.sensor = self.rig.sensor
        self.grip_force_N = float(grip_force_N)
        self.mu = float(self.sensor.spec.get("mechanics", {}).get("friction", 1.0))   # gel-part friction
        self.T_hand0 = self.rig.T_world_grasp.copy()   # the hand holding the part at its nominal start
        board_z = PART_POSITION_MM[2] + self.part.tip_z_mm - START_HEIGHT_MM
        self.board = PinBoardContact(self.part, PART_POSITION_MM[:2], board_z, clearance_mm)
        self.seed, self.camera_px, self.tactile, self.noise = int(seed), camera_px, bool(tactile), bool(noise)
        self.max_steps = MAX_STEPS if max_steps is None else int(max_steps)   # fewer: quick checks only
        self.part_index = sorted(PARTS).index(self.part.name) if self.part.name in PARTS else len(PARTS)
        self.state = None
        self._bodies = None

    # -- episode -------------------------------------------------------------------------------------------
    def reset(self, episode: int):
        if not (isinstance(episode, (int, np.integer)) and episode >= 0):
            raise UserError(f"episode={episode!r}: must be an integer >= 0")
        self.rng = np.random.default_rng([self.seed, self.part_index, int(episode)])
        start = self.T_hand0[:3, 3] + _truncated_normal(self.rng, OFFSET_STD_MM, 3)
        offset = np.zeros(3)
        offset[[0, 2]] = _truncated_normal(self.rng, OFFSET_STD_MM, 2)
        self.state = InsertionState(start, offset, Contact(start + offset, np.zeros(3), 0.0, "free"))
        self.k_gel = self._tangential_stiffness()
        # the spring between the commanded hand and the part: the arm in series with the two gels in parallel
        self.K = 1.0 / (1.0 / ARM_STIFFNESS_N_PER_MM + 1.0 / (2.0 * self.k_gel))
        return self._observe()

    def step(self, action_mm):
        st = self.state
        if st is None:
            raise UserError("step() before reset()")
        a = np.asarray(action_mm, dtype=float).reshape(-1)
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            raise UserError(f"action {action_mm!r}: must be 3 finite numbers (hand move x, y, z in mm)")
        st.hand_cmd_mm = st.hand_cmd_mm + np.clip(a, -MAX_STEP_MM, MAX_STEP_MM)
        c = self.board.solve(st.hand_cmd_mm + st.offset_mm, st.contact, self.K)
        # the gels hold at most mu x grip force each along their plane (world x, z): beyond it the part slips
        t = c.force_N[[0, 2]]
        cap = 2.0 * self.mu * self.grip_force_N
        if np.hypot(*t) > cap:
            excess = t * (1.0 - cap / np.hypot(*t))
            st.offset_mm[[0, 2]] += excess / self.K
            st.slipped_mm += float(np.hypot(*excess)) / self.K
            c.force_N[[0, 2]] = t - excess
        st.contact = c
        st.step += 1
        obs = self._observe()
        success = c.depth_mm >= SEATED_MM and not st.lost
        done = success or st.lost or st.step >= self.max_steps
        info = {"success": bool(success), "step": st.step, "depth_mm": c.depth_mm, "contact": c.state,
                "force_N": c.force_N.tolist(), "offset_mm": st.offset_mm.tolist(), "slipped_mm": st.slipped_mm,
                "lost": st.lost}
        return obs, done, info

    # -- what the robot measures ---------------------------------------------------------------------------
    def hand_position(self) -> np.ndarray:
        """Measured hand position (world, mm): the command, pushed back by the contact load through the arm."""
        st = self.state
        return st.hand_cmd_mm + st.contact.force_N / ARM_STIFFNESS_N_PER_MM

    def _grasp(self, deflection_mm=None):
        """IK and finger closing for the current hand pose with the part at its in-hand pose (unloaded, or moved by
        the gels' deflection under the contact load)."""
        T = self.T_hand0.copy()
        T[:3, 3] = self.hand_position()
        self.rig.T_world_object = np.eye(4)
        self.rig.T_world_object[:3, 3] = T[:3, 3] + self.state.offset_mm + (
            0.0 if deflection_mm is None else deflection_mm)
        reason, accepted = self.rig.grasp_at(T)
        if reason == "no_contact":       # the part slid out between the gels: lost (the episode ends)
            self.state.lost = True
            return self.rig.q_grasp, None
        if reason is not None:
            raise UserError(f"insertion {self.part.name}: the hand pose at step {self.state.step} is {reason} "
                            "(the episode left the robot's workspace)")
        return accepted

    def _tangential_stiffness(self) -> float:
        """One gel's tangential stiffness on this grasp (N/mm): a press sheared by SHEAR_PROBE_MM."""
        from tacsim import press

        _, per_side = self._grasp()
        _, _, probe_z = per_side["left"]
        res = press(self.sensor, probe_z, force=self.grip_force_N, shear=(0.0, SHEAR_PROBE_MM))
        k = float(np.hypot(*res.shear_force_N)) / SHEAR_PROBE_MM
        if not k > 0:
            raise UserError(f"insertion {self.part.name}: the grip pad does not touch the {self.sensor.name} gel")
        return k

    def _observe(self):
        from tacsim import press

        st = self.state
        f = st.contact.force_N          # the part pushes the gels with the board's force on it
        # Under the load the part moves against the gels by f / (2 k): the gels' surface, stuck to the pads,
        # moves with it, so the print moves by as much. The mechanics' shear would carry the tractions, but the
        # renderer shades uz at the grid points, where a tangential displacement alone changes nothing: the
        # print is pressed at the deflected pose instead.
        q, per_side = self._grasp(f / (2.0 * self.k_gel))
        # Each gel carries the grip force (plus half the load along the closing axis). Solved whether or not the
        # frames are rendered: it decides whether the grasp holds, the same for every policy.
        presses = {}
        for side, (T_ws, _, probe_z) in (per_side or {}).items():
            normal = self.grip_force_N + 0.5 * float(f @ -T_ws[:3, 2])   # sensor z points out of the gel
            try:
                presses[side] = press(self.sensor, probe_z, force=max(normal, 0.05))
            except BeyondGelError:       # the pad slid up to a sliver of the gel that cannot carry the grip
                st.lost, presses = True, {}
                break
        hand = self.hand_position()
        obs = {"state": np.array([*(hand - np.array([*self.board.hole, self.board.board_z])),
                                  (q[-2] + q[-1]) * 1000.0], dtype=np.float32)}
        if self.tactile:             # lost: the gels see nothing
            obs["tactile"] = {side: self.sensor.render(presses.get(side), rng=self.rng, noise=self.noise)
                              for side in ("left", "right")}
        if self.camera_px:
            obs["camera"] = self._camera()
        return obs

    # -- the side camera -----------------------------------------------------------------------------------
    def _camera(self):
        import pybullet as p

        cid = self.rig.robot.client
        if self._bodies is None:
            self._bodies = self._add_scene(p, cid)
        part_pos = (self.state.contact.position_mm / 1000.0).tolist()
        p.resetBasePositionAndOrientation(self._bodies["part"], part_pos, [0, 0, 0, 1], physicsClientId=cid)
        hole = self.board.hole / 1000.0
        target = [hole[0], hole[1], self.board.board_z / 1000.0 + 0.01]
        view = p.computeViewMatrix([target[0] + 0.12, target[1] - 0.16, target[2] + 0.06], target, [0, 0, 1])
        proj = p.computeProjectionMatrixFOV(fov=28.0, aspect=1.0, nearVal=0.02, farVal=1.0)
        _, _, rgba, _, _ = p.getCameraImage(self.camera_px, self.camera_px, view, proj,
                                            renderer=p.ER_TINY_RENDERER, physicsClientId=cid)
        return np.asarray(rgba, dtype=np.uint8).reshape(self.camera_px, self.camera_px, 4)[..., :3].copy()

    def _add_scene(self, p, cid):
        from tacsim.protocols.franka_robot import _private_dir

        path = _private_dir() / f"insertion-{self.part.name}.obj"
        self.part.full_mesh().export(path)
        part_vis = p.createVisualShape(p.GEOM_MESH, fileName=str(path), meshScale=[1e-3] * 3,
                                       rgbaColor=[0.15, 0.15, 0.18, 1.0], physicsClientId=cid)
        board_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.04, 0.03, BOARD_THICKNESS_MM / 2000.0],
                                        rgbaColor=[0.1, 0.45, 0.2, 1.0], physicsClientId=cid)
        hole = self.board.hole / 1000.0
        board = p.createMultiBody(0.0, -1, board_vis, [hole[0], hole[1],
                                                       (self.board.board_z - BOARD_THICKNESS_MM / 2.0) / 1000.0],
                                  physicsClientId=cid)
        part = p.createMultiBody(0.0, -1, part_vis, [0, 0, 0], physicsClientId=cid)
        return {"board": board, "part": part}

    def close(self):
        self.rig.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def expert_action(env: InsertionEnv, offset_error_mm=None) -> np.ndarray:
    """The scripted expert: a planner that knows the part's true in-hand pose. Above the board it hovers the pins
    1 mm up while it centres them over the holes, then descends; blocked, it lifts; inserted, it keeps centred and
    pushes down until the part is seated (the spring must beat the pins' friction, so it pushes past the part).
    offset_error_mm (3,): plan with the in-hand offset wrong by this much (an expert that misjudges the pose)."""
    st, board = env.state, env.board
    free = st.hand_cmd_mm + st.offset_mm + (0.0 if offset_error_mm is None else np.asarray(offset_error_mm))
    e = free[:2] - board.hole
    aligned = np.hypot(*e) <= 0.25 * board.radial
    tip = board.tip_height(st.contact.position_mm[2])
    if st.contact.state == "blocked":
        dz = 0.5
    elif st.contact.depth_mm > 0.0 or (aligned and tip < 1.5):
        dz = -MAX_STEP_MM
    else:
        dz = 1.0 - board.tip_height(free[2])     # hover the tips 1 mm above the board
    return np.clip(np.array([-e[0], -e[1], dz]), -MAX_STEP_MM, MAX_STEP_MM)
