"""`tacsim generate --plan PLAN.yaml`: many datasets in one call, the way FoTa is a collection, and OUT/index.json.

A plan lists entries; each expands to the cartesian product of its list-valued axes (sensors x protocols x
probe sets x frames), one `tacsim generate` job per combination:

    seed: 0                          # default for every entry
    entries:
      - sensors: [mini, svelte]      # names or spec files (relative to the plan file)
        protocols: [gantry]
        probe_sets: [6, [sphere:r=2, punch:r=3]]   # an int: the first N gantry probes; a list: --probe specs
        frames: [500]
      - sensors: [mini]
        protocols: [franka]
        tools: [screwdriver, key]
        frames: [40]
        steps: 20
        folder: franka               # datasets of this entry go to OUT/franka/ (to keep names apart)

Every job goes through the same path as a single `tacsim generate` (resume, --part, --workers, --ray); once all
are complete, OUT/index.json lists what was made (dataset, folder, sensor, protocol, counts, image size).
"""
import itertools
import json
from pathlib import Path
from typing import Annotated, Literal, Optional, Union

from pydantic import Field

from tacsim.errors import UserError
from tacsim.io import atomic_write, load_yaml, safe_name
from tacsim.schema import Number, Schema, check

INDEX_FILE = "index.json"

PosInt = Annotated[int, Field(ge=1)]


class PlanEntry(Schema):
    sensors: list[str] = Field(min_length=1, description="sensor names or spec files")
    protocols: list[Literal["gantry", "franka"]] = Field(default=["gantry"], min_length=1)
    probe_sets: list[Union[PosInt, list[str]]] = Field(
        default=[6], min_length=1, description="gantry: N (the first N gantry probes) or a list of --probe specs")
    frames: list[PosInt] = Field(default=[1000], min_length=1)
    seed: Optional[int] = None
    val_fraction: Optional[Annotated[float, Field(ge=0.0, lt=1.0)]] = None
    jpeg_quality: Optional[Annotated[int, Field(ge=1, le=100)]] = None
    shard_size: Optional[Annotated[int, Field(ge=1, le=10000)]] = None
    approach_frames: Optional[Annotated[int, Field(ge=0)]] = None
    no_contact: Optional[Annotated[float, Field(ge=0.0, lt=1.0)]] = None
    rotate: Optional[bool] = None
    force_range: Optional[Annotated[list[Number], Field(min_length=2, max_length=2)]] = None
    depth_range: Optional[Annotated[list[Number], Field(min_length=2, max_length=2)]] = None
    shear: Optional[Annotated[int, Field(ge=0)]] = None
    friction: Optional[Number] = None
    randomize: Optional[bool] = None
    tools: Optional[list[str]] = Field(default=None, min_length=1)
    init_poses: Optional[list[int]] = Field(default=None, min_length=1)
    steps: Optional[PosInt] = None
    grip_force: Optional[Number] = None
    fields: Optional[list[Literal["uz", "pressure", "ux", "uy"]]] = Field(default=None, min_length=1)
    fields_format: Optional[Literal["npy", "png16"]] = None
    fields_view: Optional[Literal["grid", "image"]] = None
    folder: Optional[str] = Field(default=None, description="subfolder of OUT for this entry's datasets")
    set: Optional[dict[str, Union[Number, str, bool, list]]] = Field(
        default=None, description="spec overrides for every sensor of the entry, as --set KEY=VALUE")


class Plan(Schema):
    seed: int = 0
    entries: list[PlanEntry] = Field(min_length=1)


def load_plan(path):
    path = Path(path)
    return check(Plan, load_yaml(path, "plan"), str(path))


def expand(plan, plan_path, out):
    """[(GenerateParams, out folder, entry index)] of a plan, one per combination."""
    from tacsim.dataset.jobs import GenerateParams

    base = Path(plan_path).resolve().parent
    jobs = []
    for i, e in enumerate(plan.entries):
        folder = Path(out) / safe_name(e.folder, f"entries[{i}].folder") if e.folder else Path(out)
        common = {k: getattr(e, k) for k in ("val_fraction", "jpeg_quality", "shard_size", "approach_frames",
                                            "no_contact", "rotate", "steps", "grip_force", "fields_format",
                                            "fields_view", "shear", "friction", "randomize")
                  if getattr(e, k) is not None}
        for k in ("force_range", "depth_range", "tools", "init_poses", "fields"):
            if getattr(e, k) is not None:
                common[k] = tuple(getattr(e, k))
        if e.set:
            common["overrides"] = tuple(e.set.items())
        for sensor, protocol, probes, frames in itertools.product(e.sensors, e.protocols, e.probe_sets, e.frames):
            if protocol == "franka" and probes != e.probe_sets[0]:
                continue  # probe sets are a gantry axis: one franka job per sensor and frame count
            local = base / sensor
            sensor_ref = str(local) if sensor.endswith((".yaml", ".yml")) and local.exists() else sensor
            probe_kw = {"probe": tuple(probes)} if isinstance(probes, list) else {"probes": probes}
            p = GenerateParams(sensor=sensor_ref, protocol=protocol, frames=frames,
                               seed=plan.seed if e.seed is None else e.seed, **probe_kw, **common)
            jobs.append((p, folder, i))
    return jobs


def check_names(jobs):
    """UserError when two jobs would write the same dataset folder."""
    from tacsim.dataset.jobs import make_job

    seen = {}
    for p, folder, i in jobs:
        for name in make_job(p).datasets:
            where = Path(folder) / name
            if where in seen:
                raise UserError(f"plan: entries[{seen[where]}] and entries[{i}] both make {where}; give one of "
                                f"them another 'folder'")
            seen[where] = i


def write_index(out, plan_path, jobs):
    """OUT/index.json: every dataset of the plan with its counts (from its metadata.json)."""
    from tacsim.dataset.jobs import make_job

    rows = []
    for p, folder, i in jobs:
        for name in make_job(p).datasets:
            d = Path(folder) / name
            meta = json.loads((d / "metadata.json").read_text())
            rows.append({"dataset": name, "path": str(d.relative_to(out)), "entry": i, "sensor": meta["generation"]
                         ["sensor"], "protocol": p.protocol, "frames": sum(s["count"] for s in meta["splits"].values()),
                         "splits": meta["splits"], "image_size": meta["image_size"], "seed": p.seed})
    index = {"format": "tacsim plan index", "plan": str(plan_path), "datasets": rows,
             "total_frames": sum(r["frames"] for r in rows), "sensors": sorted({r["sensor"] for r in rows})}
    atomic_write(Path(out) / INDEX_FILE, json.dumps(index, indent=1))
    return index
