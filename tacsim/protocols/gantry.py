"""The 3-DoF gantry protocol of the T3 paper: a textured probe lowered onto a fixed sensor until the normal
force reaches a threshold drawn uniformly from the sensor's range (0.3-2.1 N; 1.5-5 N for stiff gels).

One *press sequence* = one placement (x, y uniform over the active area, optional in-plane rotation) of one
probe, recorded at its force threshold, optionally with approach frames at lower forces on the way down, or a
no-contact frame (probe lifted above the gel). Everything a sequence draws comes from a generator seeded with
(seed, sequence id), so any sequence can be recomputed on its own — by a worker, after a resume, or by a test.
"""
from dataclasses import asdict, dataclass

import numpy as np

from tacsim.limits import label_fields

from tacsim.errors import UserError

LIFT_MM = 1.0  # height of the probe above the gel in no-contact frames

def _key(type_, doc):
    return {"type": type_, "doc": doc}


# label keys of every gantry sample, in the form `tacsim check` reads from metadata.json
LABEL_SCHEMA = {
    "family": "gantry",
    "required": ["x_mm", "y_mm", "z_mm", "obj_idx", "force_N", "probe", "contact_area_mm2", "depth_mm", "sensor",
                 "sequence", "has_contact"],
    "keys": {
        "x_mm": _key("number", "probe position in the sensor frame (mm)"),
        "y_mm": _key("number", "probe position in the sensor frame (mm)"),
        "z_mm": _key("number", "probe tip (pressing face) height in the sensor frame (mm); negative when pressed in"),
        "obj_idx": _key("integer", "probe id (0-5 for the built-in gantry probes)"),
        "probe": _key("string", "probe name"),
        "rot_deg": _key("number", "probe rotation about the sensor z axis (deg)"),
        "force_N": _key("number", "normal force at the recorded frame (N)"),
        "depth_mm": _key("number", "indentation depth from first touch (mm)"),
        "contact_area_mm2": _key("number", "contact area (mm^2)"),
        "max_pressure_kPa": _key("number", "peak contact pressure (kPa)"),
        "has_contact": _key("bool", "false for no-contact frames"),
        "strain": _key("number", "nominal strain depth_mm / gel thickness (tacsim.limits)"),
        "strain_warning": _key("bool", "strain above tacsim.limits.STRAIN_WARN: beyond the validated mechanics"),
        "sensor": _key("string", "sensor name"),
        "sequence": _key("integer", "press sequence id (the train/val split is by sequence)"),
        "frame": _key("integer", "frame index within the sequence (the last one is at the force threshold, or "
                                 "with --shear the last shear frame)"),
        "shift_mm": _key("number", "--shear: tangential probe displacement after reaching the threshold (mm)"),
        "shear_dir_deg": _key("number", "--shear: direction of the tangential displacement in the sensor frame (deg)"),
        "shear_x_N": _key("number", "--shear: tangential force on the gel along x (N)"),
        "shear_y_N": _key("number", "--shear: tangential force on the gel along y (N)"),
        "stick_ratio": _key("number", "--shear: stick area / contact area"),
        "slip_state": _key("string", "--shear: stick | partial | gross (slip)"),
    },
}

SHEAR_OVERSHOOT = 1.25  # last shear frame: this times the half-space Mindlin shift to gross slip (a layer needs less)


@dataclass
class GantryParams:
    """Protocol parameters (all recorded in the dataset metadata)."""
    n_probes: int = 6                 # use the first N gantry probes
    force_range_N: tuple = None       # None: the sensor spec's range
    approach_frames: int = 0          # extra frames at lower forces before the threshold
    no_contact_fraction: float = 0.0  # share of sequences that are a single no-contact frame
    rotate: bool = True               # draw an in-plane probe rotation
    edge_margin_mm: float = 0.0       # keep the probe axis this far inside the active area
    seed: int = 0
    depth_range_mm: tuple = None      # depth-controlled presses with depths uniform in this range (not forces)
    shear_frames: int = 0             # frames of rising tangential shift after the threshold, up to gross slip
    friction: float = None            # Coulomb mu of the shear frames (None: the spec's mechanics.friction, else 1)

    def validate(self, n_available):
        if not 1 <= self.n_probes <= n_available:
            raise UserError(f"--probes {self.n_probes}: must be 1..{n_available} (the gantry probes available)")
        if self.approach_frames < 0:
            raise UserError(f"--approach-frames {self.approach_frames}: must be >= 0")
        if not 0.0 <= self.no_contact_fraction < 1.0:
            raise UserError(f"--no-contact {self.no_contact_fraction}: must be in [0, 1)")
        if self.shear_frames < 0:
            raise UserError(f"--shear {self.shear_frames}: must be >= 0 (frames)")
        if self.friction is not None and not 0 < self.friction < 100:
            raise UserError(f"--friction {self.friction}: allowed: a friction coefficient in (0, 100)")
        if self.force_range_N is not None:
            lo, hi = self.force_range_N
            if not 0 < lo <= hi:
                raise UserError(f"--force-range {lo} {hi}: need 0 < low <= high (N)")
        if self.depth_range_mm is not None:
            lo, hi = self.depth_range_mm
            if not 0 < lo <= hi:
                raise UserError(f"--depth-range {lo} {hi}: need 0 < low <= high (mm)")
            if self.force_range_N is not None:
                raise UserError("--depth-range and --force-range: give one of them")

    def to_dict(self):
        return asdict(self)


@dataclass
class Placement:
    sequence: int
    probe_index: int
    x: float
    y: float
    rot: float
    force: float
    contact: bool

    def forces(self, approach_frames):
        """Forces of the recorded frames: evenly spaced approach frames, then the threshold."""
        k = approach_frames
        return [self.force * (i + 1) / (k + 1) for i in range(k + 1)]


@dataclass
class ShapeProbe:
    """An analytic probe (tacsim.mechanics.shapes spec such as "sphere:r=2") for the gantry."""
    name: str
    obj_idx: int
    shape: str

    def describe(self):
        return {"name": self.name, "obj_idx": self.obj_idx, "kind": "shape", "spec": self.shape}


def probe_heightfield(grid, probe, x, y, rot):
    """Underside height field of a gantry probe (a library/mesh Probe or a ShapeProbe) placed at (x, y, rot)."""
    if isinstance(probe, ShapeProbe):
        from tacsim.mechanics import shapes

        return shapes.heightfield(grid, probe.shape, x=x, y=y, rot=rot)
    from tacsim.probes import raster

    return raster.heightfield(grid, probe.mesh, raster.pose_matrix(x, y, 0.0, rot))


def probes_from_args(items, units="mm"):
    """The probes of `--probe A --probe B ...`, obj_idx in the order given: analytic shapes, library probes
    (name or obj_idx) or mesh files."""
    import dataclasses
    import os

    from tacsim.mechanics import shapes
    from tacsim import probes as library

    out = []
    for k, item in enumerate(items):
        if item.partition(":")[0] in shapes.SHAPES:
            shapes.parse(item)  # validate now: one clear line naming the spec
            out.append(ShapeProbe(name=item.replace(":", "_").replace(",", "_").replace("=", ""), obj_idx=k,
                                  shape=item))
            continue
        if os.path.splitext(item)[1].lower() in (".stl", ".obj", ".ply", ".off", ".glb"):
            probe = library.user_probe(item, units=units)
        else:
            try:
                probe = library.get_probe(int(item) if item.isdigit() else item)
            except UserError as e:
                raise UserError(f"--probe {item!r}: not an analytic shape ({', '.join(shapes.SHAPES)}), a mesh "
                                f"file or a library probe: {e}") from None
        out.append(dataclasses.replace(probe, obj_idx=k))
    names = [p.name for p in out]
    if len(set(names)) != len(names):
        raise UserError(f"--probe: the same probe given twice ({names})")
    return out


def press_labels(base, res, stiff, frame, sensor):
    """The labels of a normal press frame (a drawn stiffness s scales the force and pressure back to the drawn gel)."""
    return dict(base, z_mm=-res.probe_offset_mm, force_N=res.force_N * stiff, depth_mm=res.depth_mm,
                contact_area_mm2=res.contact_area_mm2, max_pressure_kPa=res.max_pressure_kPa * stiff,
                has_contact=res.force_N > 0, frame=frame, **label_fields(sensor, res.depth_mm))


class Gantry:
    """Draws and simulates press sequences for one sensor and a list of probes."""

    def __init__(self, sensor, probes, params: GantryParams, randomizer=None):
        params.validate(len(probes))
        self.sensor = sensor
        self.randomizer = randomizer  # a tacsim.sensors.randomize.Randomizer: a new look per sequence
        self.probes = probes[: params.n_probes]
        self.params = params
        self.force_range = tuple(params.force_range_N or sensor.force_range_N)

    def placement(self, sequence):
        """The random draws of one sequence (a pure function of seed and sequence id)."""
        rng = np.random.default_rng([self.params.seed, sequence])
        xmin, xmax, ymin, ymax = self.sensor.grid.active_xy_mm
        m = self.params.edge_margin_mm
        x = float(rng.uniform(xmin + m, xmax - m))
        y = float(rng.uniform(ymin + m, ymax - m))
        rot = float(rng.uniform(0.0, 360.0)) if self.params.rotate else 0.0
        # the threshold: a force (N), or with depth_range_mm a depth (mm) drawn in the same place of the stream
        force = float(rng.uniform(*(self.params.depth_range_mm or self.force_range)))
        contact = bool(rng.random() >= self.params.no_contact_fraction)
        # probes in turn, so every class is equally represented in any prefix of the dataset
        return Placement(sequence, sequence % len(self.probes), x, y, rot, force, contact)

    def frames(self, sequence, with_result=False):
        """Yield (image RGB uint8, labels dict) for each recorded frame of a sequence; with_result: also the
        PressResult (None for a no-contact frame), for dense ground truth."""
        from tacsim.mechanics.engine import press

        pl = self.placement(sequence)
        probe = self.probes[pl.probe_index]
        noise_rng = np.random.default_rng([self.params.seed, sequence, 1])
        sensor, drawn, stiff = self.sensor, None, 1.0
        if self.randomizer is not None:
            drawn = self.randomizer.draw(sequence)
            sensor, stiff = self.randomizer.sensor_for(drawn), drawn["stiffness"]
        base = self._base(pl, probe, drawn)

        def image(res):
            return self._image(sensor, drawn, res, noise_rng)

        probe_z = probe_heightfield(sensor.grid, probe, pl.x, pl.y, pl.rot)
        if not pl.contact:
            gap = float((probe_z - sensor.grid.surface_z)[sensor.grid.gel_mask].min())
            labels = dict(base, z_mm=LIFT_MM - gap, force_N=0.0, depth_mm=0.0, contact_area_mm2=0.0,
                          max_pressure_kPa=0.0, has_contact=False, frame=0, **label_fields(sensor, 0.0))
            yield (image(None), labels, None) if with_result else (image(None), labels)
            return
        by_depth = self.params.depth_range_mm is not None
        res = None
        for frame, level in enumerate(pl.forces(self.params.approach_frames)):
            # a drawn stiffness s: the nominal gel at force F/s deforms as the drawn one at F (linear elasticity);
            # each approach frame's solve starts from the previous frame's pressure
            res = press(sensor, probe_z, depth=level) if by_depth else \
                press(sensor, probe_z, force=level / stiff, warm=res)
            labels = press_labels(base, res, stiff, frame, sensor)
            yield (image(res), labels, res) if with_result else (image(res), labels)
        yield from self._shear_frames(sensor, stiff, image, pl, probe_z, res, base, with_result)

    @property
    def batchable(self):
        """Whether sequences are one frictionless force-controlled press each (what `frames_batched` solves)."""
        from tacsim.mechanics.engine import interface_of

        p = self.params
        return (p.approach_frames == 0 and p.shear_frames == 0 and p.depth_range_mm is None
                and interface_of(self.sensor).kind == "frictionless")

    def frames_batched(self, sequences, batch):
        """frames(seq, with_result=True) for each of `sequences`, flattened, with the presses of up to `batch`
        sequences of one gel solved together (tacsim.mechanics.batch: the GPU path; the same frames within the
        solver tolerance). Needs `batchable`."""
        from tacsim.mechanics.batch import press_batch

        jobs = []  # (sequence, placement, probe, gel, stiffness, draw, probe_z) of the contact sequences
        for seq in sequences:
            pl = self.placement(seq)
            if not pl.contact:
                jobs.append((seq, None))
                continue
            probe = self.probes[pl.probe_index]
            gel, drawn, stiff = self.sensor, None, 1.0
            if self.randomizer is not None:  # the press needs the drawn gel only; the look is set before rendering
                drawn = self.randomizer.draw(seq)
                gel, stiff = self.randomizer.gel_for(drawn), drawn["stiffness"]
            jobs.append((seq, (pl, probe, gel, stiff, drawn, probe_heightfield(gel.grid, probe, pl.x, pl.y, pl.rot))))
        results = {}
        contact = [(seq, j) for seq, j in jobs if j is not None]
        for gel in {id(j[2]) for _, j in contact}:  # randomised thickness variants are separate gels
            group = [(seq, j) for seq, j in contact if id(j[2]) == gel]
            for k in range(0, len(group), batch):
                part = group[k:k + batch]
                solved = press_batch(part[0][1][2], [j[5] for _, j in part], [j[0].force / j[3] for _, j in part])
                results.update((seq, r) for (seq, _), r in zip(part, solved))
        for seq, j in jobs:
            if j is None:
                yield from self.frames(seq, with_result=True)
                continue
            pl, probe, sensor, stiff, drawn, _ = j
            if drawn is not None:
                sensor = self.randomizer.sensor_for(drawn)  # this sequence's look on its gel
            res = results[seq]
            image = self._image(sensor, drawn, res, np.random.default_rng([self.params.seed, seq, 1]))
            yield image, press_labels(self._base(pl, probe, drawn), res, stiff, 0, sensor), res

    def _image(self, sensor, drawn, res, noise_rng):
        """A frame of a press (None: no contact): rendered with camera noise, or randomised with the draw's camera."""
        if drawn is None:
            return sensor.render(res, rng=noise_rng)
        return self.randomizer.finish(sensor.render(res, noise=False), drawn, noise_rng)

    def _base(self, pl, probe, drawn):
        base = {"x_mm": pl.x, "y_mm": pl.y, "obj_idx": int(probe.obj_idx), "probe": probe.name,
                "rot_deg": pl.rot, "sensor": self.sensor.name, "sequence": int(pl.sequence)}
        return base if drawn is None else dict(base, randomization=drawn)

    def _shear_frames(self, sensor, stiff, image, pl, probe_z, res, base, with_result=False):
        """At the threshold force, shift the probe tangentially in even steps (direction drawn per sequence) until
        past the shift that gross slip needs on a half-space (Mindlin: 3 mu P (2 - nu) / (16 G a)): the frames go
        stick -> partial slip -> gross slip, with a Coulomb interface. `sensor`/`stiff`/`image`: the sequence's
        (possibly randomised) sensor, its stiffness factor and its image function."""
        from tacsim.mechanics.engine import interface_of, press

        n = self.params.shear_frames
        if n == 0 or res.force_N <= 0:
            return
        mu = self.params.friction if self.params.friction is not None else interface_of(sensor, "coulomb").mu
        gel = sensor.gel
        G = gel.E_MPa / (2 * (1 + gel.nu))
        a = max(np.sqrt(res.contact_area_mm2 / np.pi), sensor.grid.dx_mm)
        gross = 3 * mu * res.force_N * (2 - gel.nu) / (16 * G * a)
        direction = float(np.random.default_rng([self.params.seed, pl.sequence, 2]).uniform(0.0, 360.0))
        c, s = np.cos(np.radians(direction)), np.sin(np.radians(direction))
        for k in range(1, n + 1):
            shift = SHEAR_OVERSHOOT * gross * k / n
            r = press(sensor, probe_z, force=res.force_N, shear=(shift * c, shift * s), interface="coulomb", mu=mu)
            labels = dict(base, z_mm=-r.probe_offset_mm, force_N=r.force_N * stiff, depth_mm=r.depth_mm,
                          contact_area_mm2=r.contact_area_mm2, max_pressure_kPa=r.max_pressure_kPa * stiff,
                          has_contact=r.force_N > 0, frame=self.params.approach_frames + k, shift_mm=shift,
                          shear_dir_deg=direction, shear_x_N=r.shear_force_N[0] * stiff,
                          shear_y_N=r.shear_force_N[1] * stiff, stick_ratio=r.stick_ratio, slip_state=r.slip_state,
                          **label_fields(sensor, r.depth_mm))
            yield (image(r), labels, r) if with_result else (image(r), labels)

    @property
    def frames_per_sequence(self):
        return self.params.approach_frames + 1 + self.params.shear_frames
