"""`tacsim generate` (gantry): FoTa layout, labels, determinism, resume, and clear errors for bad input."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from tacsim.cli import main as tacsim



def gen(spec, out, *extra):
    return tacsim(["generate", "--sensor", str(spec), "--probes", "3", "-n", "30", "--out", str(out),
                   "--seed", "3", *extra])


def shard_bytes(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(Path(root).rglob("*.tar"))}


@pytest.fixture(scope="module")
def dataset(small_spec, tmp_path_factory):
    out = tmp_path_factory.mktemp("gen")
    assert gen(small_spec, out) == 0
    return out


def test_layout_check_and_t3_style_webdataset_read(dataset):
    import webdataset as wds

    ds = dataset / "cnc_mini_small"
    assert (ds / "metadata.json").exists()
    total = 0
    for split in ("train", "val"):
        count = int((ds / split / "count.txt").read_text().split()[0])
        shards = sorted((ds / split).glob("data-*.tar"))
        assert shards and shards[0].name == "data-000000.tar"
        url = str(ds / split / f"data-{{000000..{len(shards) - 1:06d}}}.tar")
        samples = list(wds.WebDataset(url, shardshuffle=False).decode("pil").to_tuple("jpg", "json"))
        assert len(samples) == count
        img, labels = samples[0]
        assert img.size == (80, 60)
        for key in ("x_mm", "y_mm", "z_mm", "obj_idx", "force_N", "probe", "contact_area_mm2", "depth_mm",
                    "sensor", "sequence"):
            assert key in labels
        total += count
    assert total == 30
    assert tacsim(["check", str(dataset)]) == 0


def read_samples(ds):
    import webdataset as wds

    out = {}
    for split in ("train", "val"):
        for shard in sorted((ds / split).glob("data-*.tar")):
            for s in wds.WebDataset(str(shard), shardshuffle=False).decode("rgb8"):
                out[s["__key__"]] = (split, s["jpg"], s["json"])
    return out


def test_labels_recomputed_from_metadata(dataset, small_spec):
    from tacsim.probes import raster
    from tacsim.mechanics.engine import press
    from tacsim.protocols.gantry import Gantry, GantryParams
    from tacsim.probes import gantry_probes
    from tacsim.sensors import load_sensor

    ds = dataset / "cnc_mini_small"
    meta = json.loads((ds / "metadata.json").read_text())["generation"]
    sensor = load_sensor(small_spec)
    assert meta["sensor_spec"] == json.loads(json.dumps(sensor.spec))
    g = Gantry(sensor, gantry_probes(), GantryParams(**meta["params"]))
    samples = read_samples(ds)
    splits = {}
    for key, (split, img, labels) in list(samples.items())[:6]:
        pl = g.placement(labels["sequence"])
        assert labels["obj_idx"] == pl.probe_index and labels["probe"] == g.probes[pl.probe_index].name
        assert labels["x_mm"] == pytest.approx(pl.x) and labels["y_mm"] == pytest.approx(pl.y)
        lo, hi = meta["force_range_N"]
        assert lo <= labels["force_N"] <= hi
        pz = raster.heightfield(sensor.grid, g.probes[pl.probe_index].mesh, raster.pose_matrix(pl.x, pl.y, 0, pl.rot))
        res = press(sensor, pz, force=labels["force_N"])
        assert labels["depth_mm"] == pytest.approx(res.depth_mm, rel=1e-3)
        assert labels["z_mm"] == pytest.approx(-res.probe_offset_mm, abs=1e-4)
        # the contact sits where the label says: the pressure's centroid is under the probe footprint
        ys, xs = np.nonzero(res.pressure.cpu().numpy() > 0)
        cx, cy = sensor.grid.x[xs].mean().item(), sensor.grid.y[ys].mean().item()
        assert abs(cx - labels["x_mm"]) < 5 and abs(cy - labels["y_mm"]) < 5
        # and the image differs from the background there
        diff = np.abs(img.astype(np.float32) - sensor.background().astype(np.float32)).sum(2)
        assert diff.max() > 30
        splits.setdefault(labels["sequence"], set()).add(split)
    assert all(len(s) == 1 for s in splits.values())  # one sequence, one split


@pytest.mark.slow  # worker processes: each starts its own torch + Taichi
def test_same_seed_same_bytes_any_worker_count(dataset, small_spec, tmp_path):
    assert gen(small_spec, tmp_path, "--workers", "2") == 0
    assert shard_bytes(tmp_path) == shard_bytes(dataset)


@pytest.mark.slow  # worker processes: each starts its own torch + Taichi
def test_resume_after_kill_9(small_spec, dataset, tmp_path):
    cmd = [sys.executable, "-m", "tacsim", "generate", "--sensor", str(small_spec), "--probes", "3", "-n", "30",
           "--out", str(tmp_path), "--seed", "3"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    parts = tmp_path / "cnc_mini_small" / ".parts"
    deadline = time.time() + 240
    while time.time() < deadline and not list(parts.glob("chunk-*.tar")) and proc.poll() is None:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (tmp_path / "cnc_mini_small" / "metadata.json").exists(), "the run finished before the kill"
    assert gen(small_spec, tmp_path) == 0
    assert shard_bytes(tmp_path) == shard_bytes(dataset)
    keys = list(read_samples(tmp_path / "cnc_mini_small"))
    assert len(keys) == len(set(keys)) == 30


def test_bad_input_gets_one_clear_message(small_spec, dataset, capsys):
    cases = [
        (["generate", "--sensor", "no_such_sensor", "-n", "5", "--out", "/tmp/x"], "unknown sensor 'no_such_sensor'"),
        (["generate", "--sensor", str(small_spec), "-n", "0", "--out", "/tmp/x"], "-n 0"),
        (["generate", "--sensor", str(small_spec), "--probes", "7", "-n", "5", "--out", "/tmp/x"], "--probes 7"),
        # a finished dataset is never silently overwritten (the same arguments keep it: test_plan_...)
        (["generate", "--sensor", str(small_spec), "--probes", "3", "-n", "30", "--out", str(dataset),
          "--seed", "5"], "complete"),
        (["press", "--sensor", str(small_spec), "--probe", "/nonexistent/part.stl", "--force", "1"], "part.stl"),
    ]
    for argv, expected in cases:
        capsys.readouterr()
        assert tacsim(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and expected in err and "Traceback" not in err, err


def test_folder_holding_a_different_dataset_is_refused(small_spec, tmp_path, capsys):
    from tacsim.dataset.shards import DatasetWriter

    DatasetWriter(tmp_path, "cnc_mini_small", {"another": "run"})  # an unfinished run with other arguments
    assert gen(small_spec, tmp_path) == 2
    assert "different arguments" in capsys.readouterr().err
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "cnc_mini_small").mkdir()
    (tmp_path / "other" / "cnc_mini_small" / "notes.txt").write_text("not a dataset")
    assert gen(small_spec, tmp_path / "other") == 2
    assert "not empty" in capsys.readouterr().err


def test_press_cli_json(small_spec, tmp_path, capsys):
    out = tmp_path / "p.png"
    assert tacsim(["press", "--sensor", str(small_spec), "--probe", "sphere:r=3", "--force", "2", "--x", "1",
                   "--out", str(out), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    for key in ("force_N", "depth_mm", "contact_area_mm2", "max_pressure_kPa", "image"):
        assert key in res
    assert res["force_N"] == pytest.approx(2.0, rel=0.01)
    assert res["depth_mm"] > 0 and res["contact_area_mm2"] > 0 and res["max_pressure_kPa"] > 0
    assert Path(res["image"]).stat().st_size > 0


def test_set_overrides_a_spec_field_for_press_and_generate(small_spec, tmp_path, capsys):
    """--set gives the same dotted spec overrides to both commands: a thinner gel is stiffer at equal force."""
    def depth(*extra):
        assert tacsim(["press", "--sensor", str(small_spec), "--probe", "sphere:r=3", "--force", "1", "--json",
                       "--out", str(tmp_path / "p.png"), *extra]) == 0
        return json.loads(capsys.readouterr().out)["depth_mm"]

    assert depth("--set", "gel.thickness_mm=1.5") < 0.9 * depth()
    assert tacsim(["generate", "--sensor", str(small_spec), "-n", "3", "--out", str(tmp_path), "--quiet",
                   "--set", "gel.thickness_mm=1.5", "--set", "name=mini_thin"]) == 0
    meta = json.loads((tmp_path / "cnc_mini_thin" / "metadata.json").read_text())
    assert meta["generation"]["sensor_spec"]["gel"]["thickness_mm"] == 1.5
    assert tacsim(["press", "--sensor", str(small_spec), "--probe", "sphere:r=3", "--force", "1",
                   "--out", str(tmp_path / "q.png"), "--set", "gel.nu=0.7"]) == 2
    assert "field 'gel.nu'" in capsys.readouterr().err


def test_franka_dataset_labels_round_trip(small_spec, tmp_path):
    from tacsim.protocols.franka import FrankaRig, labels_to_pose, press_step

    assert tacsim(["generate", "--protocol", "franka", "--sensor", str(small_spec), "--tools", "screwdriver",
                   "-n", "4", "--steps", "2", "--out", str(tmp_path), "--seed", "2"]) == 0
    assert tacsim(["check", str(tmp_path)]) == 0
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["screwdriver_Mini_small_Mini_small_init_pose_0_labeled_left",
                     "screwdriver_Mini_small_Mini_small_init_pose_0_labeled_right"]
    from tacsim.sensors import load_sensor

    sensor = load_sensor(small_spec)
    with FrankaRig(sensor, "screwdriver", init_pose=0, seed=2) as rig:
        steps = {(s.trajectory, s.step, s.side): s for s in rig.trajectory(0, 2)}
    for name in names:
        for key, (split, img, labels) in read_samples(tmp_path / name).items():
            if labels["trajectory"] != 0:
                continue
            step = steps[(0, labels["step"], labels["side"])]
            expected = press_step(sensor, step, np.random.default_rng(0)).labels
            T = labels_to_pose(labels)
            assert np.allclose(T, labels_to_pose(expected), atol=1e-5)
            # pose in the sensor frame -> world: the object's orientation is the one the rig fixed (the press
            # only moves it along the sensor's z)
            T_world = step.T_world_sensor @ T
            assert np.allclose(T_world[:3, :3], step.T_world_object[:3, :3], atol=1e-5)


def test_parts_then_merge_are_byte_identical_to_one_run(small_spec, dataset, tmp_path, capsys):
    ds = tmp_path / "cnc_mini_small"
    assert gen(small_spec, tmp_path, "--part", "2/2") == 0
    assert not (ds / "metadata.json").exists() and not (ds / "train").exists()  # a part never assembles
    capsys.readouterr()
    assert tacsim(["merge", str(tmp_path)]) == 2  # part 1's chunk is missing: named, nothing written
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "chunk ids 0" in err and not (ds / "train").exists()
    assert gen(small_spec, tmp_path, "--part", "1/2") == 0
    assert gen(small_spec, tmp_path, "--part", "1/2") == 0  # resumes per part: nothing left to do
    capsys.readouterr()
    assert tacsim(["merge", str(tmp_path), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert [m["dataset"] for m in report["merged"]] == ["cnc_mini_small"]
    assert shard_bytes(tmp_path) == shard_bytes(dataset)
    assert (ds / "metadata.json").read_bytes() == (dataset / "cnc_mini_small" / "metadata.json").read_bytes()
    assert (ds / "background.png").read_bytes() == (dataset / "cnc_mini_small" / "background.png").read_bytes()
    for bad in ("3/2", "0/2", "x"):
        assert gen(small_spec, tmp_path / "bad", "--part", bad) == 2
        assert "--part" in capsys.readouterr().err


PPID, NICE = 1, 16  # positions in /proc/PID/stat after the command name (fields 4 and 19 of proc(5))


def _stat_field(pid, index):
    """One integer field of /proc/PID/stat, counted after the parenthesised command name (which may hold spaces)."""
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[index])


def _descends_from(pid, ancestor):
    """Whether process `pid` is a descendant of `ancestor` (its parent chain in /proc)."""
    while pid > 1:
        try:
            pid = _stat_field(pid, PPID)
        except (OSError, IndexError, ValueError):
            return False
        if pid == ancestor:
            return True
    return False


def _kill_first_ray_chunk_worker(stop, killed):
    """Kill -9 the first Ray worker seen running a chunk (its process title is 'ray::_run_chunk'): one of this
    test's own Ray (descendants of this process), never another run's on the same machine (parallel test runs)."""
    me = os.getpid()
    while not stop.is_set() and not killed:
        for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
            try:
                pid = int(cmdline.parent.name)
                if cmdline.read_bytes().startswith(b"ray::_run_chunk") and _descends_from(pid, me):
                    nice = _stat_field(pid, NICE)
                    os.kill(pid, signal.SIGKILL)
                    killed.append((pid, nice))
                    return
            except OSError:
                continue
        time.sleep(0.05)


@pytest.mark.slow  # starts a local Ray and its worker processes
def test_ray_local_run_is_byte_identical_and_survives_a_dead_worker(small_spec, dataset, tmp_path):
    """A local Ray of one CPU: its worker is killed on its first chunk, Ray reruns that chunk in a fresh worker,
    which then runs the other chunk too (two worker start-ups, ~12 s each on 2 cores; 2 CPUs started three)."""
    import threading

    pytest.importorskip("ray")
    stop, killed = threading.Event(), []
    killer = threading.Thread(target=_kill_first_ray_chunk_worker, args=(stop, killed), daemon=True)
    killer.start()
    try:
        assert gen(small_spec, tmp_path, "--ray", "--workers", "1") == 0
    finally:
        stop.set()
        killer.join()
    assert killed, "no Ray worker was seen running a chunk"
    # at the caller's niceness (0 in CI; the suite run under `nice` gives its workers as much), not Ray's 15
    assert killed[0][1] == os.nice(0), "Ray's workers ran niceness 15: beside any other job they crawl"
    assert shard_bytes(tmp_path) == shard_bytes(dataset)
    keys = list(read_samples(tmp_path / "cnc_mini_small"))
    assert len(keys) == len(set(keys)) == 30


def test_plan_makes_a_collection_and_its_index(small_spec, dataset, tmp_path, capsys):
    plan = tmp_path / "plan.yaml"
    plan.write_text(yaml.safe_dump({"seed": 3, "entries": [
        {"sensors": [str(small_spec)], "probe_sets": [3], "frames": [30]},
        {"sensors": [str(small_spec)], "probe_sets": [["sphere:r=2"]], "frames": [6], "folder": "spheres"}]}))
    out = tmp_path / "out"
    assert tacsim(["generate", "--plan", str(plan), "--out", str(out)]) == 0
    index = json.loads((out / "index.json").read_text())
    assert [(d["dataset"], d["path"], d["frames"]) for d in index["datasets"]] == [
        ("cnc_mini_small", "cnc_mini_small", 30), ("cnc_mini_small", "spheres/cnc_mini_small", 6)]
    assert index["total_frames"] == 36
    # an entry is the same job as the one-line command: the same bytes
    assert shard_bytes(out / "cnc_mini_small") == shard_bytes(dataset / "cnc_mini_small")
    meta = json.loads((out / "spheres/cnc_mini_small/metadata.json").read_text())
    assert [p["name"] for p in meta["generation"]["probes"]] == ["sphere_r2"]
    assert tacsim(["check", str(out)]) == 0
    # a plan stopped after its first dataset resumes: the finished one is kept as it is, the rest is made
    import shutil

    first = (out / "cnc_mini_small" / "metadata.json").stat().st_mtime_ns
    shutil.rmtree(out / "spheres")
    (out / "index.json").unlink()
    capsys.readouterr()
    assert tacsim(["generate", "--plan", str(plan), "--out", str(out)]) == 0
    assert "cnc_mini_small: already complete with these arguments" in capsys.readouterr().err
    assert (out / "cnc_mini_small" / "metadata.json").stat().st_mtime_ns == first
    assert json.loads((out / "index.json").read_text()) == index
    # ... but a finished dataset made with other arguments is never silently kept
    assert tacsim(["generate", "--sensor", str(small_spec), "--probes", "3", "-n", "30", "--out", str(out),
                   "--seed", "4"]) == 2
    assert "dataset is complete; use --overwrite" in capsys.readouterr().err
    # two entries writing one folder, an unknown key: one line each, nothing written
    clash = tmp_path / "clash.yaml"
    clash.write_text(yaml.safe_dump({"entries": [{"sensors": [str(small_spec)], "probe_sets": [1, 2]}]}))
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"entries": [{"sensors": [str(small_spec)], "frame": [5]}]}))
    for p, expected in ((clash, "both make"), (bad, "unknown key 'entries[0].frame'")):
        capsys.readouterr()
        assert tacsim(["generate", "--plan", str(p), "--out", str(tmp_path / "none")]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and expected in err, err
        assert not (tmp_path / "none").exists()


@pytest.mark.parametrize("fmt", ["npy", "png16"])
def test_dense_fields_beside_the_images(small_spec, tmp_path, fmt):
    import webdataset as wds

    from tacsim.dataset.fields import decode
    from tacsim.dataset.shards import iter_samples
    from tacsim.sensors import load_sensor

    assert gen(small_spec, tmp_path, "-n", "6", "--fields", "uz,pressure,ux", "--fields-format", fmt) == 0
    assert tacsim(["check", str(tmp_path)]) == 0  # the declared field entries are part of the format
    grid = load_sensor(small_spec).grid
    ds = tmp_path / "cnc_mini_small"
    n = 0
    for shard in sorted(ds.glob("*/data-*.tar")):
        for key, members in iter_samples(shard):
            labels = json.loads(members["json"])
            f = decode(members, labels)
            assert set(f) == {"uz", "pressure", "ux"} and f["uz"].shape == (grid.ny, grid.nx)
            # the fields are the press's: peak indentation ~ the depth label (the gel is flat), and the
            # pressure integrates to the normal force
            assert f["uz"].max() == pytest.approx(labels["depth_mm"], rel=0.05, abs=2e-3)
            assert float(f["pressure"].sum()) * grid.dx_mm ** 2 == pytest.approx(labels["force_N"], rel=0.02)
            n += 1
    assert n == 6
    if fmt == "npy":  # a plain webdataset pipeline decodes them too
        shard = sorted(ds.glob("train/data-*.tar"))[0]
        sample = next(iter(wds.WebDataset(str(shard), shardshuffle=False).decode("rgb8")))
        assert sample["uz.npy"].dtype == np.float32 and sample["jpg"].shape == (60, 80, 3)
