"""Probe library: the six gantry probes, the Franka tool objects, user meshes and YAML-described probes."""
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import trimesh
import yaml

from tacsim.errors import UserError
from tacsim.probes import gantry_probes, get_probe, load_library, load_mesh, tool_objects, user_probe
from tacsim.probes.build import build_gantry_mesh, make_body
from tacsim.probes.library import GANTRY_FILE
from tacsim.probes.probe import mesh_digest

TOOL_NAMES = ["screwdriver", "plier_handle", "tape_measure", "key", "folding_knife", "clamp", "wrench",
              "puzzle_piece", "wire_stripper", "box", "punch"]


def grid(ny, nx, dx):
    x = (torch.arange(nx, dtype=torch.float32) - (nx - 1) / 2) * dx
    y = (torch.arange(ny, dtype=torch.float32) - (ny - 1) / 2) * dx
    return SimpleNamespace(ny=ny, nx=nx, dx_mm=dx, x=x, y=y)


def test_six_gantry_probes_in_the_probe_frame():
    probes = gantry_probes()
    assert [p.obj_idx for p in probes] == list(range(6))
    assert len({p.name for p in probes}) == 6
    for p in probes:
        m = p.mesh
        assert m.is_watertight and m.volume > 0, p.name
        lo, hi = m.bounds
        assert lo[2] == pytest.approx(0.0, abs=1e-9), p.name          # pressing face / tip at z = 0
        assert hi[2] > 8.0, p.name                                      # body extends along +z
        assert np.allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-6), p.name  # axis on x = y = 0
        assert p.kind == "gantry" and p.describe()["faces"] == len(m.faces)


def test_gantry_textures_are_at_gantry_scale():
    """Texture = rasterised underside minus the untextured body surface: 0.1-0.5 mm deep over part of the face."""
    from tacsim.probes.raster import heightfield

    g = grid(161, 161, 0.05)
    xx, yy = np.meshgrid(g.x.numpy(), g.y.numpy())
    for p in gantry_probes():
        body = make_body(p.spec["body"], p.name)
        h = heightfield(g, p.mesh).cpu().numpy()
        inside = (xx ** 2 + yy ** 2 < 3.3 ** 2) & np.isfinite(h)
        texture = h - body.surface_z(xx, yy)
        texture -= texture[inside].min()  # raised features: the base face sits `depth` above the tip
        relief = texture[inside]
        assert 0.1 <= relief.max() <= 0.5, (p.name, relief.max())
        featured = np.mean(relief > 0.05)
        assert 0.05 < featured < 0.9, (p.name, featured)


def test_gantry_meshes_are_reproducible():
    entries = yaml.safe_load(GANTRY_FILE.read_text())["probes"]
    for p in (gantry_probes()[0], gantry_probes()[5]):
        rebuilt = build_gantry_mesh(entries[p.obj_idx], p.name)
        assert mesh_digest(rebuilt) == mesh_digest(p.mesh)
    code = ("import yaml; from tacsim.probes.library import GANTRY_FILE; from tacsim.probes.probe import mesh_digest; "
            "from tacsim.probes.build import build_gantry_mesh; "
            "e = yaml.safe_load(GANTRY_FILE.read_text())['probes'][0]; print(mesh_digest(build_gantry_mesh(e, 'p')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == mesh_digest(gantry_probes()[0].mesh)


def test_tool_objects_real_scale_and_graspable():
    tools = tool_objects()
    assert [t.name for t in tools] == TOOL_NAMES
    assert [t.obj_idx for t in tools] == list(range(len(TOOL_NAMES)))
    for t in tools:
        assert t.mesh.is_watertight and t.mesh.volume > 0, t.name
        extent = np.ptp(t.mesh.vertices, axis=0)
        assert 40.0 < extent.max() < 250.0, (t.name, extent)            # hand-tool sizes, in mm
        width = t.grasp_width_mm
        assert width is not None and 1.0 < width < 80.0, (t.name, width)  # the Panda opens to 80 mm
        # the jaws, closing along y at the origin, meet the object on both sides, at the fingertips' height
        section = t.mesh.section(plane_origin=[0, 0, 0], plane_normal=[1, 0, 0]).vertices
        assert section[:, 1].min() < 0 < section[:, 1].max() and section[:, 2].min() < 0 < section[:, 2].max()


def test_get_probe_by_index_name_tool_and_file(tmp_path):
    assert get_probe(2).name == get_probe("2").name == "ridges"
    assert get_probe("dimples").obj_idx == 1
    assert get_probe("tool:box").kind == "tool" and get_probe("wrench").name == "wrench"
    path = tmp_path / "cube.stl"
    trimesh.creation.box(extents=[2, 3, 4]).export(path)
    p = get_probe(str(path))
    assert p.kind == "user" and p.name == "cube"
    for bad in (6, -1, "nosuch", "tool:dimples"):
        with pytest.raises(UserError, match="allowed"):
            get_probe(bad)


def test_user_mesh_units_and_recentring(tmp_path):
    path = tmp_path / "part.obj"
    box = trimesh.creation.box(extents=[0.01, 0.02, 0.005])
    box.apply_translation([0.1, 0.2, 0.3])
    box.export(path)
    mesh = load_mesh(path, units="m")
    assert np.allclose(np.ptp(mesh.vertices, axis=0), [10, 20, 5])
    assert np.allclose(mesh.bounds[0], [95, 190, 297.5])           # own frame kept, scaled to mm
    p = user_probe(path, units="cm")
    assert np.allclose(p.mesh.bounds, [[-0.05, -0.1, 0], [0.05, 0.1, 0.05]])
    with pytest.raises(UserError, match="allowed mm, cm, m, in"):
        load_mesh(path, units="ft")


def test_user_mesh_errors_name_the_file(tmp_path):
    missing = tmp_path / "missing.stl"
    junk = tmp_path / "junk.stl"
    junk.write_bytes(b"\x00\x01 this is not a mesh" * 3)
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing here\n")
    flat = tmp_path / "flat.obj"
    flat.write_text("v 0 0 0\nv 1 1 1\nv 2 2 2\nf 1 2 3\n")  # one zero-area triangle
    for path, why in ((missing, "not found"), (junk, "unreadable|no triangles|degenerate"),
                      (empty, "no triangles|unreadable"), (flat, "degenerate|no triangles")):
        with pytest.raises(UserError, match=why) as err:
            load_mesh(path)
        assert str(path) in str(err.value)


def test_probes_described_in_a_user_yaml(tmp_path):
    lib = tmp_path / "mine.yaml"
    lib.write_text(yaml.safe_dump({"probes": [
        {"name": "hi_box", "body": {"shape": "box", "size": [6, 4], "length": 5},
         "features": [{"mode": "raise", "pattern": "text", "text": "HI", "height": 2.5, "stroke": 0.5,
                       "depth": 0.25}]}]}))
    (probe,) = load_library(lib)
    assert probe.name == "hi_box" and probe.obj_idx == 0 and probe.mesh.is_watertight
    assert probe.mesh.bounds[0, 2] == pytest.approx(0.0, abs=1e-9)
    assert probe.mesh.bounds[1, 2] == pytest.approx(5.25, abs=1e-6)  # raised letters under the base face

    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"probes": [{"name": "x", "body": {"shape": "sphere", "diameter": 3}}]}))
    with pytest.raises(UserError, match=r"bad.yaml.*'shape'.*allowed: cylinder, dome, pyramid, box"):
        load_library(bad)
    bad.write_text(yaml.safe_dump({"probes": [{"name": "x", "body": {"shape": "cylinder", "diameter": 4},
                                              "features": [{"mode": "engrave", "pattern": "text", "text": "a~",
                                                            "height": 2, "stroke": 0.4, "depth": 0.2}]}]}))
    with pytest.raises(UserError, match="character '~' has no glyph"):
        load_library(bad)
    bad.write_text(yaml.safe_dump({"probes": [{"name": "x", "body": {"shape": "cylinder", "diameter": -4}}]}))
    with pytest.raises(UserError, match="'diameter' must be > 0"):
        load_library(bad)
