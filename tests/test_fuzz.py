"""Fuzz test (issues 10, 21): over 600 generated bad sensor specs, --set / --vary overrides, t3 configs, probe
strings, meshes and corrupted shards through the CLIs, in-process, and one regression case per reported defect. Each must end with exit status 2 (1 for `tacsim check`), at most one line on stderr
(an `error: ...` line, bounded in length), no traceback (an unexpected exception fails the test), within a time
limit, and nothing may be written outside the output folder."""
import contextlib
import json
import shutil
import signal
import sys
import tarfile
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from tacsim.cli import main as tacsim
from tacsim.t3.cli import main as t3

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
from t3_shards import write_dataset  # noqa: E402

CASE_SECONDS = 30  # per case: a hang (an alias bomb, a loop) fails instead of stalling the suite
MAX_LINE = 820     # an error line never carries an unbounded value (tacsim.cli.MAX_ERROR_CHARS)

BAD_VALUES = [None, -1, 0, -1e30, 1e30, float("nan"), float("inf"), "", "x" * 5000, "1e-3x", [], [1, 2, 3],
              {"a": 1}, True, [[1, 2], [3]], "../../etc", "\x00", -0.0, 10**30, [float("nan")] * 3]


@contextlib.contextmanager
def time_limit(seconds, what):
    def boom(*_):
        raise TimeoutError(f"{what}: still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, boom)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def run_case(capsys, tool, argv, allowed=(2,), what=""):
    with time_limit(CASE_SECONDS, what or " ".join(map(str, argv))[:200]):
        try:
            rc = tool([str(a) for a in argv])
        except SystemExit as e:  # argparse: a bad option is one line too (tacsim.cli.OneLineParser)
            rc = e.code
    cap = capsys.readouterr()
    lines = [line for line in cap.err.splitlines() if line.strip()]
    assert rc in allowed, f"{what}: exit {rc}, stderr {cap.err[:500]!r}"
    assert "Traceback" not in cap.err and "Traceback" not in cap.out, what
    if rc == 2:
        assert len(lines) == 1 and lines[0].startswith("error: "), f"{what}: stderr {cap.err[:800]!r}"
        assert len(lines[0]) <= MAX_LINE, f"{what}: {len(lines[0])}-character error line"
    return rc, cap


def tree(root):
    return {str(p.relative_to(root)) for p in Path(root).rglob("*")}


def set_path(data, path, value):
    d = data
    for k in path[:-1]:
        d = d[k]
    d[path[-1]] = value


def leaves(data, prefix=()):
    if isinstance(data, dict):
        for k, v in data.items():
            yield from leaves(v, prefix + (k,))
    elif isinstance(data, list) and data and all(isinstance(v, dict) for v in data):
        for i, v in enumerate(data):
            yield from leaves(v, prefix + (i,))
    else:
        yield prefix


def mutations(doc, rng, n):
    """n mutated copies of a YAML document as text: a leaf set to a bad value, a key dropped, an unknown key,
    a wrong top-level type, or raw garbage."""
    paths = list(leaves(doc))
    out = []
    for i in range(n):
        d = json.loads(json.dumps(doc))
        kind = i % 5
        p = paths[rng.integers(len(paths))]
        if kind in (0, 1):
            set_path(d, p, BAD_VALUES[rng.integers(len(BAD_VALUES))])
        elif kind == 2:
            parent = d
            for k in p[:-1]:
                parent = parent[k]
            parent.pop(p[-1], None) if isinstance(parent, dict) else parent.pop()
        elif kind == 3:
            set_path(d, p[:-1] + (f"unknown_{i}",), 1) if len(p) > 1 else d.update({f"unknown_{i}": 1})
        text = yaml.safe_dump(d, allow_unicode=True)
        if kind == 4:
            text = [bytes(rng.integers(0, 256, 300, dtype=np.uint8)),       # binary garbage
                    "a: &a [x, x]\nb: [*a, *a]\n",                           # aliases
                    "- just\n- a list\n", "{unclosed: [1, 2\n", "",          # wrong type, bad YAML, empty
                    "key: value\n" * 3][i // 5 % 6]
        out.append(text)
    return out


@pytest.fixture(scope="module")
def spec_doc():
    return yaml.safe_load((REPO / "sensors/specs/mini.yaml").read_text())


def write(path, text):
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


def test_fuzz_sensor_specs(tmp_path, capsys, spec_doc, monkeypatch):
    rng = np.random.default_rng(101)
    monkeypatch.chdir(tmp_path)
    before = tree(tmp_path)
    refused = 0
    for i, text in enumerate(mutations(spec_doc, rng, 120)):
        spec = write(tmp_path / f"spec{i}.yaml", text)
        rc, cap = run_case(capsys, tacsim, ["sensors", spec, "--json"], allowed=(0, 2), what=f"spec {i}")
        if rc == 0:
            json.loads(cap.out)  # a mutation that stayed valid: still pure JSON
        refused += rc == 2
    assert refused >= 90, refused  # nearly every mutation is bad input, and each was one line
    assert tree(tmp_path) - before == {f"spec{i}.yaml" for i in range(120)}


def test_fuzz_spec_names_never_escape_the_output_folder(tmp_path, capsys, spec_doc, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "specs").mkdir()
    names = ["../escaped", "x/../../../escaped", "/abs/path", ".hidden", "a\\b", "..", "nul\x00byte", "x" * 300,
             "ok/but/nested", " spaced "]
    out = tmp_path / "out"
    before = tree(tmp_path)
    for i, name in enumerate(names):
        d = dict(spec_doc, name=name)
        spec = write(tmp_path / "specs" / f"n{i}.yaml", yaml.safe_dump(d))
        for argv in (["generate", "--sensor", spec, "-n", "1", "--out", out],
                     ["preview", "--sensor", spec, "--out", out]):
            run_case(capsys, tacsim, argv, what=f"name {name!r}: {argv[0]}")
    new = tree(tmp_path) - before
    assert all(p.startswith(("specs", "out")) for p in new), new
    assert not list(out.rglob("*.tar")) and not list(out.rglob("*.png"))


def test_fuzz_t3_configs(tmp_path, capsys, monkeypatch):
    """Every mutated config goes through the whole validation; `t3 eval` then needs a checkpoint that is not
    there, so a mutation that stays valid also ends in one line (and nothing trains)."""
    monkeypatch.setenv("TACSIM_CACHE", str(tmp_path / "cache"))
    monkeypatch.chdir(tmp_path)
    data = tmp_path / "data"
    write_dataset(data, "cnc_svelte", "svelte", n_train=8, n_val=4, seed=1)
    write_dataset(data, "cnc_mini", "mini", n_train=8, n_val=4, seed=2)
    doc = yaml.safe_load((REPO / "configs/tacsim_pretrain_mae.yaml").read_text())
    doc["data"]["root"] = str(data)
    doc["run"]["out_dir"] = str(tmp_path / "runs")
    rng = np.random.default_rng(202)
    before = tree(tmp_path)
    for i, text in enumerate(mutations(doc, rng, 160)):
        cfg = write(tmp_path / f"cfg{i}.yaml", text)
        run_case(capsys, t3, ["eval", "--config", cfg, "--checkpoint", tmp_path / "no_such_checkpoint"],
                 what=f"config {i}")
    for i, override in enumerate(["train.lr=nan", "train.lr=1e400", "train.steps=-1", "data.batch_size=0",
                                  "model.size=huge", "model.img_size=17", "nope.key=1", "train.lr", "=",
                                  "data.datasets=[]",
                                  # issue 21 items 2-4, 7: names that become module keys or paths, no upper bounds
                                  "data.datasets.0.sensor=sv.elte", "data.datasets.0.sensor=../x",
                                  "model.encoders=[sv.elte]", "model.img_size=100000", "data.batch_size=1000000000",
                                  "train.eval_batch_size=1000000000", "run.name=../../../x", "run.name=a/b",
                                  "data.datasets.7.sensor=x", "train.lr.x=1", "train.lr=" + "9" * 100000]):
        run_case(capsys, t3, ["pretrain", "--config", REPO / "configs/tacsim_pretrain_mae.yaml",
                              "--set", f"data.root={data}", "--set", override], what=f"--set {override}")
    new = tree(tmp_path) - before
    assert all(p.startswith(("cfg", "cache")) for p in new), sorted(new)[:10]


@pytest.fixture(scope="module")
def small_spec(tmp_path_factory, spec_doc):
    d = json.loads(json.dumps(spec_doc))
    d["name"] = "mini_fuzz"
    d["mechanics"]["dx_mm"] = 0.3
    d["camera"]["resolution"] = [48, 64]
    return write(tmp_path_factory.mktemp("fz") / "mini_fuzz.yaml", yaml.safe_dump(d))


def probe_strings(rng, folder):
    shapes = ["sphere", "paraboloid", "cylinder", "punch", "cone", "edge", "dimples"]
    vals = ["-1", "0", "nan", "inf", "-inf", "1e400", "x", "", "1,2", "=", "1e-400"]
    out = []
    for s in shapes:
        for _ in range(4):
            key = ["r", "l", "angle", "w", "pitch", "depth", "zz"][rng.integers(7)]
            out.append(f"{s}:{key}={vals[rng.integers(len(vals))]}")
        out.append(f"{s}:r")  # no value
    out += ["dimples", "punch", "gantry:99", "gantry:-1", "gantry:", "tool:", "tool:nope", "tool:letters_t3",
            "nope:r=1", ":", "", "99", "-3", "x" * 20000, "sphere:" + "r=1," * 2000, "letters_t3:r=1",
            str(folder / "missing.stl"), str(folder / "../../x.obj"), "sphere:r=2:r=3", "cone:r=2,angle=95",
            "edge:angle=180", "SPHERE:r=2"]
    for suffix in (".stl", ".obj", ".ply", ".off", ".glb"):
        for k in range(3):
            p = folder / f"garbage{k}{suffix}"
            p.write_bytes([b"", bytes(rng.integers(0, 256, 2000, dtype=np.uint8)), b"solid x\nendsolid x\n"][k])
            out.append(str(p))
    return out


def test_fuzz_probe_strings(tmp_path, capsys, small_spec, monkeypatch):
    rng = np.random.default_rng(303)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "in").mkdir()
    cases = probe_strings(rng, tmp_path / "in")
    assert len(cases) >= 60
    before = tree(tmp_path)
    for probe in cases:
        run_case(capsys, tacsim, ["press", "--sensor", small_spec, "--probe", probe, "--depth", "0.2", "--out",
                                  tmp_path / "out" / "p.png"], what=f"--probe {probe[:60]!r}")
    for bad in (["--x", "nan"], ["--force", "-1"], ["--depth", "inf"], ["--shear", "1", "nan"], ["--depth", "99"],
                ["--units", "furlong", "--probe", str(tmp_path / "in" / "garbage1.stl")], ["--out", "p.bmp"]):
        argv = ["press", "--sensor", small_spec, "--probe", "sphere:r=2", *(["--force", "1"] if "--force" not in
                bad and "--depth" not in bad else []), *bad]
        run_case(capsys, tacsim, argv, what=" ".join(bad))
    assert tree(tmp_path) == before  # refused before anything was written


@pytest.fixture(scope="module")
def good_dataset(tmp_path_factory):
    from tacsim.dataset.shards import DatasetWriter
    from tacsim.io import encode_jpeg
    from tacsim.dataset.jobs import with_range
    from tacsim.protocols.gantry import LABEL_SCHEMA

    root = tmp_path_factory.mktemp("good")
    rng = np.random.default_rng(0)
    w = DatasetWriter(root, "cnc_fz", {"sensor_spec": {"gel": {"thickness_mm": 3.0}}}, shard_size=4)
    samples = []
    for i in range(16):
        img = rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)
        lab = {"x_mm": 0.1 * i, "y_mm": 0.0, "z_mm": -0.5, "obj_idx": i % 6, "force_N": 1.0, "probe": "p",
               "contact_area_mm2": 3.0, "depth_mm": 0.5, "sensor": "x", "sequence": i, "has_contact": True}
        samples.append((f"k{i:03d}", "val" if i % 4 == 0 else "train", encode_jpeg(img, 90), lab))
    w.write_chunk(0, samples)
    w.finalize({"label_schema": with_range(LABEL_SCHEMA, "obj_idx", range(6))}, background=np.zeros((24, 32, 3), np.uint8), progress=False)
    return root / "cnc_fz"


def corrupt(ds, rng, i):
    """One random, always-detectable corruption of the dataset at `ds` (a copy)."""
    shards = sorted(ds.glob("*/data-*.tar"))
    shard = shards[rng.integers(len(shards))]
    kind = i % 8
    data = shard.read_bytes()
    if kind == 0:  # truncated at a random point before the end of the last member's data (the zero blocks
        with tarfile.open(shard) as tar:  # after it carry nothing)
            last = list(tar)[-1]
        shard.write_bytes(data[: int(rng.integers(1, last.offset_data + last.size))])
    elif kind == 1:  # a member's header block overwritten
        b = bytearray(data)
        with tarfile.open(shard) as tar:
            offsets = [m.offset for m in tar]
        at = offsets[int(rng.integers(len(offsets)))]
        b[at:at + 512] = bytes(rng.integers(0, 256, 512, dtype=np.uint8))
        shard.write_bytes(bytes(b))
    elif kind == 2:  # garbage instead of a tar
        shard.write_bytes(bytes(rng.integers(0, 256, len(data), dtype=np.uint8)))
    elif kind == 3:  # count.txt wrong or garbage
        (shard.parent / "count.txt").write_text(["999\n", "x\n", ""][i // 8 % 3])
    elif kind == 4:  # a label value out of range, non-finite or of the wrong type
        key, value = [("obj_idx", 99), ("x_mm", float("nan")), ("depth_mm", 7.0), ("obj_idx", "two")][i // 8 % 4]
        rewrite_json(shard, lambda t: json.dumps(dict(json.loads(t), **{key: value})))
    elif kind == 5:  # a label file that is not JSON
        rewrite_json(shard, lambda t: t[: len(t) // 2])
    elif kind == 6:  # a shard missing from the numbering
        shard.rename(shard.with_name("data-000077.tar"))
    else:  # a JPEG cut short
        rewrite_member(shard, ".jpg", lambda b: b[:40])


def rewrite_member(shard, ext, edit):
    import io

    with tarfile.open(shard) as tar:
        members = [(m, tar.extractfile(m).read()) for m in tar]
    done = False
    with tarfile.open(shard, "w") as tar:
        for m, data in members:
            if not done and m.name.endswith(ext):
                data, done = edit(data), True
                m.size = len(data)
            tar.addfile(m, io.BytesIO(data))


def rewrite_json(shard, edit):
    rewrite_member(shard, ".json", lambda b: edit(b.decode()).encode())


def test_fuzz_corrupted_shards(tmp_path, capsys, good_dataset):
    rng = np.random.default_rng(404)
    assert tacsim(["check", str(good_dataset)]) == 0
    capsys.readouterr()
    for i in range(64):
        ds = tmp_path / f"c{i}" / "cnc_fz"
        shutil.copytree(good_dataset, ds)
        corrupt(ds, rng, i)
        before = tree(tmp_path)
        run_case(capsys, tacsim, ["check", ds, "--json"], allowed=(1,), what=f"check, corruption {i}")
        run_case(capsys, tacsim, ["flat-filter", ds, "--json"], allowed=(0, 2), what=f"flat-filter, corruption {i}")
        assert tree(tmp_path) == before  # check and flat-filter only read


# ------------------------------------------------------------------------------------------ issue 21 (round 3)
def spec_keys(doc, prefix=""):
    """Every dotted key of a spec, list items by index (optics.leds.0.intensity)."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from spec_keys(v, f"{prefix}{k}.")
    elif isinstance(doc, list) and doc and isinstance(doc[0], dict):
        for i, v in enumerate(doc):
            yield from spec_keys(v, f"{prefix}{i}.")
    else:
        yield prefix[:-1]


SET_VALUES = ["-1", "nan", "inf", "1e400", "[]", "{a: 1}", "[1, 2, 3]", "x" * 200, "''", "[8192, 8192]", "true",
              "-0.0", "1e30", "[nan, nan, nan]", "9" * 5000]


def test_fuzz_overrides(tmp_path, capsys, small_spec, spec_doc, monkeypatch):
    """--set on press (the values --set and --vary share: tacsim.io.parse_value) and --vary on design: each a clean
    result or one line, refused before anything is written; list indices are indexed or refused, never turned
    into mappings (item 15)."""
    rng = np.random.default_rng(505)
    monkeypatch.chdir(tmp_path)
    keys = sorted(set(spec_keys(spec_doc)) - {"name", "description", "encoder"})
    cases = [f"{keys[rng.integers(len(keys))]}={SET_VALUES[rng.integers(len(SET_VALUES))]}" for _ in range(140)]
    cases += ["optics.leds.99.intensity=1", "optics.leds.-1.intensity=1", "optics.leds.x.intensity=1",
              "gel.E_MPa.x=1", "gel..E_MPa=1", ".=1", "gel.E_MPa=" + "9" * 100000, "camera.resolution=[8192,8192]"]
    before = tree(tmp_path)
    refused = 0
    for i, item in enumerate(cases):
        rc, _ = run_case(capsys, tacsim, ["press", "--sensor", small_spec, "--probe", "sphere:r=2", "--depth", "0.1",
                                          "--set", item, "--out", tmp_path / "out" / f"s{i}.png", "--no-noise"],
                         allowed=(0, 2), what=f"--set {item[:60]}")
        refused += rc == 2
    assert refused >= 120, refused
    written = tree(tmp_path) - before
    assert all(p.startswith("out") for p in written), sorted(written)[:5]
    # one meaning of none; list values in --vary; a design --out that is a file fails before any measuring
    from tacsim.design.variants import parse_vary
    from tacsim.io import parse_assignments

    assert parse_assignments(["markers=none"]) == {"markers": None} == dict([parse_vary("markers=none")[:1] + (None,)])
    assert parse_vary("camera.resolution=[64,80],[48,64]") == ("camera.resolution", [[64, 80], [48, 64]])
    (tmp_path / "afile").write_text("x")
    vary = [f"{keys[rng.integers(len(keys))]}={SET_VALUES[rng.integers(len(SET_VALUES))]},0" for _ in range(40)]
    vary += ["camera.resolution=[8192,8192],[64,80]", "gel.E_MPa=", "=1,2", "gel.E_MPa=1,1", "gel.E_MPa=[1,2"]
    for i, item in enumerate(vary):
        run_case(capsys, tacsim, ["design", "--sensor", small_spec, "--vary", item, "--out", tmp_path / "d",
                                  "--quick"], what=f"--vary {item[:60]}")
    t0 = time.perf_counter()
    run_case(capsys, tacsim, ["design", "--sensor", small_spec, "--vary", "gel.E_MPa=0.3,0.6", "--out",
                              tmp_path / "afile", "--quick"], what="design --out a file")
    assert time.perf_counter() - t0 < 5   # refused up front, not after the measurements (item 13)
    assert not (tmp_path / "d").exists()


def test_round3_defects(tmp_path, capsys, small_spec, monkeypatch):
    """One case per defect of issue 21 that the generated cases above do not reach."""
    import trimesh

    monkeypatch.chdir(tmp_path)
    press = ["press", "--sensor", small_spec, "--probe", "sphere:r=2", "--force", "1"]
    out = tmp_path / "out"
    # 1, 16: --seed is 0..2^63-1 on every command, one line; --help shows every default
    for argv in (["generate", "--sensor", small_spec, "-n", "4", "--out", out], [*press, "--out", out / "p.png"],
                 ["preview", "--sensor", small_spec, "--out", out], ["design", "--sensor", small_spec, "--vary",
                                                                      "gel.E_MPa=0.3,0.6", "--out", out]):
        for seed in ("-1", str(2 ** 63), "1.5", "x"):
            run_case(capsys, tacsim, [*argv, "--seed", seed], what=f"{argv[0]} --seed {seed}")
    with pytest.raises(SystemExit):
        tacsim(["generate", "--help"])
    text = " ".join(capsys.readouterr().out.split()).split("options:", 1)[1]   # past the usage lines
    for option, default in (("--seed SEED", 0), ("--jpeg-quality JPEG_QUALITY", 90), ("--units UNITS", "mm"),
                            ("--approach-frames APPROACH_FRAMES", 0)):
        assert f"(default: {default})" in text.split(option, 1)[1][:160], option
    # 5: the camera resolution's limit is what a CPU renders in about a minute
    run_case(capsys, tacsim, [*press, "--set", "camera.resolution=[8192,8192]", "--out", out / "p.png"])
    # 8: an output that is a symbolic link is never written through
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    (tmp_path / "lnk.png").symlink_to(victim)
    run_case(capsys, tacsim, [*press, "--out", tmp_path / "lnk.png"], what="--out a symlink")
    assert victim.read_text() == "keep me" and (tmp_path / "lnk.png").is_symlink()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (tmp_path / "lnkdir").symlink_to(elsewhere)
    for argv in (["generate", "--sensor", small_spec, "-n", "2", "--out", tmp_path / "lnkdir"],
                 ["preview", "--sensor", small_spec, "--out", tmp_path / "lnkdir"]):
        run_case(capsys, tacsim, argv, what=f"{argv[0]} --out a symlinked folder")
    (tmp_path / "lnk.yaml").symlink_to(victim)
    run_case(capsys, tacsim, ["calibrate", "taxim:gelsight", "--base", "gelsight_r15", "--ball-radius", "2", "--out",
                              tmp_path / "lnk.yaml"], what="calibrate --out a symlink")   # before the fit
    assert list(elsewhere.iterdir()) == [] and victim.read_text() == "keep me"
    # 9: a mesh with a non-finite vertex is refused; an open mesh is pressed with a warning
    box = trimesh.creation.box(extents=[4, 4, 2])
    v = box.vertices.copy()
    v[0, 0] = np.nan
    trimesh.Trimesh(v, box.faces, process=False).export(tmp_path / "nan.stl")
    _, cap = run_case(capsys, tacsim, ["press", "--sensor", small_spec, "--probe", tmp_path / "nan.stl", "--force",
                                       "1", "--out", out / "n.png"], what="NaN vertex")
    assert "non-finite" in cap.err
    trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.2]], [[0, 1, 2], [1, 3, 2], [0, 2, 3]],
                    process=False).export(tmp_path / "open.stl")
    _, cap = run_case(capsys, tacsim, ["press", "--sensor", small_spec, "--probe", tmp_path / "open.stl", "--depth",
                                       "0.1", "--out", out / "o.png"], allowed=(0,), what="open mesh")
    assert "not closed" in cap.err
    # 11: a force that cannot be reached is an error, not "no contact" at exit 0; absurd shape sizes are refused
    for argv in ([*press[:4], "sphere:r=1e300", "--force", "2"], [*press, "--x", "400"]):
        run_case(capsys, tacsim, [*argv, "--out", out / "f.png"], what=" ".join(map(str, argv[4:])))
    assert not (out / "f.png").exists()


def test_check_counts_problems_per_split_and_never_reads_through_links(tmp_path, capsys, good_dataset):
    """Item 12: each split row counts its own problems; a shard that is a link is refused, not read; a missing
    metadata.json is a warning."""
    ds = tmp_path / "cnc_fz"
    shutil.copytree(good_dataset, ds)
    val = sorted((ds / "val").glob("data-*.tar"))
    val[0].unlink()
    val[0].symlink_to("/etc/passwd")
    (ds / "metadata.json").unlink()
    rc, cap = run_case(capsys, tacsim, ["check", ds], allowed=(1,), what="check")
    rows = {line.split()[1]: line for line in cap.out.splitlines() if line.startswith("cnc_fz")}
    assert rows["train"].rstrip().endswith("ok") and "problem" in rows["val"]
    assert "symbolic link" in cap.out and "passwd" not in cap.out.split("symbolic link")[0]
    assert "no metadata.json" in cap.out
    report = json.loads(run_case(capsys, tacsim, ["check", ds, "--json"], allowed=(1,))[1].out)
    assert report["datasets"][0]["splits"]["train"]["n_problems"] == 0


def test_t3_eval_leaves_out_a_corrupt_val_image_and_needs_no_init(tmp_path, capsys, monkeypatch):
    """Items 10, 14: `t3 eval` warns about a corrupt val JPEG and leaves it out of n and the metrics; a config
    whose model.init (training only) is missing still evaluates."""
    monkeypatch.chdir(tmp_path)
    data = tmp_path / "data"
    write_dataset(data, "cnc_svelte", "svelte", n_train=8, n_val=5, seed=1)
    cfg = REPO / "configs/tacsim_finetune_cls_svelte.yaml"
    sets = ["--set", f"data.root={data}", "--set", "data.workers=0", "--set", "data.batch_size=4",
            "--set", f"run.out_dir={tmp_path / 'run'}", "--set", "train.precision=fp32"]
    train = ["--set", "train.steps=1", "--set", "train.warmup_steps=0", "--set", "train.unfreeze_at=1",
             "--set", "train.checkpoint_every=1"]
    run_case(capsys, t3, ["finetune", "--config", cfg, *sets, *train, "--quiet"], what="finetune without init")
    assert run_case(capsys, t3, ["finetune", "--config", cfg, *sets, *train, "--set", "model.init=null", "--quiet"],
                    allowed=(0,))[0] == 0
    ckpt = tmp_path / "run" / "final"
    rc, cap = run_case(capsys, t3, ["eval", "--config", cfg, "--checkpoint", ckpt, "--json", *sets], allowed=(0,))
    assert json.loads(cap.out)["results"][0]["n"] == 5
    shard = sorted((data / "cnc_svelte" / "val").glob("*.tar"))[0]
    rewrite_member(shard, ".jpg", lambda b: b[:40])
    rc, cap = run_case(capsys, t3, ["eval", "--config", cfg, "--checkpoint", ckpt, "--json", *sets], allowed=(0,))
    row = json.loads(cap.out)["results"][0]
    assert row["n"] == 4 and row["corrupt"] == 1 and "corrupt image" in cap.err
