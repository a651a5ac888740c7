"""Issue 10, first use: package data in the wheel, shipped configs, pure JSON on stdout, progress without a
terminal, --version/--quiet/help defaults, and the validity limits of a press (items 1-4, 8, 9)."""
import fnmatch
import io
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from tacsim.cli import main
from tacsim.errors import UserError
from tacsim.limits import STRAIN_WARN

REPO = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------------------------- 1-2 packaging
def test_every_data_file_of_a_package_is_package_data():
    """What a non-editable install needs (specs, probe libraries, glyphs, configs) is matched by package-data:
    the wheel lacked probes/*.yaml and configs/ (item 1). .ci/wheel_check builds and uses the real wheel."""
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    dirs = cfg["package-dir"]

    def folder(package):  # a package's folder: its own package-dir entry, else its parent's + its last name
        if package in dirs:
            return dirs[package]
        parent, _, last = package.rpartition(".")
        return f"{folder(parent)}/{last}"

    folders = {folder(p): p for p in cfg["packages"]}
    assert set(dirs) <= set(cfg["packages"]), "a mapped package is not listed in packages"
    tracked = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True).stdout.split()
    missing = []
    for f in tracked:
        owners = [d for d in folders if f.startswith(d + "/")]
        if f.endswith(".py") or not owners:
            continue  # code, or outside every package (tests/, bench/, docs)
        d = max(owners, key=len)  # the deepest package holding the file
        globs = cfg.get("package-data", {}).get(folders[d], [])
        if not any(fnmatch.fnmatch(f[len(d) + 1:], g) for g in globs):
            missing.append(f)
    assert not missing, f"data files a wheel would not ship: {missing}"
    assert (REPO / ".ci/wheel_check").exists() and ".ci/wheel_check" in (REPO / ".ci/run").read_text()


def test_init_config_writes_the_shipped_config_and_keeps_an_existing_file(tmp_path, capsys):
    from tacsim.configs import CONFIG_DIR
    from tacsim.t3.cli import main as t3

    assert t3(["init-config"]) == 0
    assert "tacsim_pretrain_mae" in capsys.readouterr().out.split()
    out = tmp_path / "cfg"
    assert t3(["init-config", "tacsim_pretrain_mae", "--out", str(out)]) == 0
    assert (out / "tacsim_pretrain_mae.yaml").read_bytes() == (CONFIG_DIR / "tacsim_pretrain_mae.yaml").read_bytes()
    (out / "tacsim_pretrain_mae.yaml").write_text("mine")
    assert t3(["init-config", "tacsim_pretrain_mae", "--out", str(out)]) == 2
    assert (out / "tacsim_pretrain_mae.yaml").read_text() == "mine"
    assert "exists" in capsys.readouterr().err
    assert t3(["init-config", "nope", "--out", str(out)]) == 2


def test_generate_writes_where_the_shipped_configs_read():
    """The README's first command feeds its configs: generate's default --out is the configs' data.root."""
    from tacsim.cli import build_parser, COMMANDS

    args = build_parser("tacsim", "", COMMANDS).parse_args(["generate", "--sensor", "svelte"])
    text = (REPO / "configs/tacsim_pretrain_mae.yaml").read_text()
    assert args.out == "out/data" and "${TACSIM_DATA:-out/data}" in text


# ----------------------------------------------------------------------------- 3-4 output streams
def test_press_json_is_the_only_thing_on_stdout(tmp_path, small_spec):
    """Taichi's banner and "Starting on arch" line stay off stdout (a fresh process: the banner is at import).
    The mini at a quarter of its resolution: the process is the point, not the sensor (1.5 s less)."""
    env = dict(os.environ, OMP_NUM_THREADS="1", TACSIM_ARCH="cpu")
    env.pop("ENABLE_TAICHI_HEADER_PRINT", None)
    r = subprocess.run([sys.executable, "-m", "tacsim.cli", "press", "--sensor", str(small_spec), "--probe",
                        "sphere:r=2", "--force", "2", "--json", "--out", str(tmp_path / "p.png")],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)  # the whole of stdout is one JSON object
    assert out["contact"] is True and out["force_N"] == pytest.approx(2.0, rel=1e-3)
    assert "Taichi" not in r.stdout and "Taichi" not in r.stderr


def test_progress_is_plain_lines_without_a_terminal_and_silent_when_quiet():
    from tacsim import progress

    buf = io.StringIO()  # not a terminal
    bar = progress.tqdm(total=4, desc="gen", unit="chunk", file=buf, interval=0)
    for _ in range(4):
        bar.update(1)
    bar.set_postfix(frames_per_s="3.0")
    bar.close()
    lines = buf.getvalue().splitlines()
    assert "\r" not in buf.getvalue() and len(lines) == 5
    assert lines[1].startswith("gen: 2/4 chunk (50%)") and "ETA" in lines[1] and "frames_per_s=3.0" in lines[-1]
    progress.set_quiet(True)
    try:
        buf = io.StringIO()
        with progress.tqdm(total=3, file=buf, interval=0) as bar:
            bar.update(3)
        assert buf.getvalue() == ""
    finally:
        progress.set_quiet(False)


def test_version_help_defaults_and_quiet(capsys):
    from tacsim import __version__ as tacsim_version
    from tacsim.t3.cli import main as t3

    assert tacsim_version == tomllib.loads((Path(__file__).parent.parent / "pyproject.toml").read_text())[
        "project"]["version"]

    for tool in (main, t3):
        with pytest.raises(SystemExit) as e:
            tool(["--version"])
        assert e.value.code == 0 and tacsim_version in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    assert "sub-command per module" not in text and "stdout" in text
    with pytest.raises(SystemExit):
        main(["generate", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "(default: 1000)" in text and "(default: 6)" in text and "--quiet" in text
    for cmd in ("press", "preview", "check", "flat-filter", "sensors"):
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        assert "--quiet" in capsys.readouterr().out


# ---------------------------------------------------------------------------------- 8-9 validity
@pytest.fixture(scope="module")
def mini():
    from tacsim.sensors import load_sensor

    return load_sensor("mini")


def test_press_refuses_going_through_the_gel(mini):
    from tacsim import press, shapes

    probe_z = shapes.heightfield(mini.grid, "sphere:r=2")
    with pytest.raises(UserError, match="3 mm gel thickness"):
        press(mini, probe_z, depth=3.0)  # refused before solving
    with pytest.raises(UserError, match="beyond the gel"):
        press(mini, probe_z, force=1e6)  # solved, then refused: depth 5754 mm on a 3 mm gel
    with pytest.raises(UserError, match="not a finite number"):
        press(mini, probe_z, force=float("nan"))
    with pytest.raises(UserError, match="shear"):
        press(mini, probe_z, force=1.0, shear=(float("inf"), 0.0))


def test_press_cli_flags_large_strain_and_says_no_contact(tmp_path, capsys):
    img = str(tmp_path / "p.png")
    assert main(["press", "--sensor", "mini", "--probe", "sphere:r=2", "--depth", "2.2", "--json", "--out", img]) == 0
    cap = capsys.readouterr()
    out = json.loads(cap.out)
    assert out["strain"] == pytest.approx(2.2 / 3.0, rel=1e-4) and out["strain"] > STRAIN_WARN
    assert out["strain_warning"] is True and "warning: strain" in cap.err
    assert main(["press", "--sensor", "mini", "--probe", "sphere:r=2", "--depth", "0.2", "--x", "500", "--json",
                 "--out", img]) == 0
    cap = capsys.readouterr()
    out = json.loads(cap.out)
    assert out["contact"] is False and out["force_N"] == 0 and "no contact" in cap.err
    # a force asked for that cannot build up is an error, not "no contact" at exit 0 (issue 21, item 11)
    assert main(["press", "--sensor", "mini", "--probe", "sphere:r=2", "--force", "1", "--x", "500", "--json",
                 "--out", img]) == 2
    cap = capsys.readouterr()
    assert cap.out == "" and "never touches the gel" in cap.err
    for bad in (["--x", "nan"], ["--y", "inf"], ["--rot=-inf"], ["--shear", "nan", "0"]):
        assert main(["press", "--sensor", "mini", "--force", "1", "--out", img, *bad]) == 2
        assert "not a finite number" in capsys.readouterr().err
    assert main(["press", "--sensor", "digit", "--depth", "4", "--out", img]) == 2
    assert "2.5 mm gel thickness" in capsys.readouterr().err


def test_generate_refuses_non_finite_options(tmp_path, capsys):
    for bad in (["--force-range", "1", "inf"], ["--val-fraction", "nan"], ["--no-contact", "nan"],
                ["--grip-force", "inf"]):
        assert main(["generate", "--sensor", "mini", "-n", "2", "--out", str(tmp_path), *bad]) == 2
        assert "not a finite number" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_check_flags_labels_out_of_range(tmp_path, capsys):
    """A press deeper than the gel recorded in the labels, and an obj_idx outside the schema's range, are
    problems; strain_warning samples are counted as a warning."""
    from tacsim.dataset.check import check_path
    from tacsim.dataset.shards import DatasetWriter
    from tacsim.io import encode_jpeg
    from tacsim.protocols.gantry import LABEL_SCHEMA
    from tacsim.dataset.jobs import with_range

    jpg = encode_jpeg(np.zeros((8, 8, 3), np.uint8), 90)
    labels = [{"x_mm": 0.0, "y_mm": 0.0, "z_mm": -1.0, "obj_idx": 2, "depth_mm": 1.0, "strain_warning": False},
              {"x_mm": 0.0, "y_mm": 0.0, "z_mm": -1.0, "obj_idx": 2, "depth_mm": 2.0, "strain_warning": True},
              {"x_mm": 0.0, "y_mm": 0.0, "z_mm": -1.0, "obj_idx": 99, "depth_mm": 1.0, "strain_warning": False},
              {"x_mm": 0.0, "y_mm": 0.0, "z_mm": -1.0, "obj_idx": 0, "depth_mm": 3.5, "strain_warning": True}]
    schema = with_range(LABEL_SCHEMA, "obj_idx", range(6))
    schema["required"] = ["x_mm", "y_mm", "z_mm", "obj_idx"]
    w = DatasetWriter(tmp_path, "cnc_x", {"sensor_spec": {"gel": {"thickness_mm": 3.0}}})
    w.write_chunk(0, [(f"k{i}", "train" if i else "val", jpg, lab) for i, lab in enumerate(labels)])
    meta = w.finalize({"label_schema": schema}, progress=False)
    assert meta["strain_warnings"] == {"train": 2, "val": 0}  # per split, in metadata.json as well
    report = check_path(tmp_path, progress=False)
    ds = report["datasets"][0]
    assert not report["ok"] and ds["n_problems"] == 2, ds["problems"]
    assert any("'obj_idx' = 99 is out of range" in p for p in ds["problems"])
    assert any("'depth_mm' = 3.5 is out of range" in p for p in ds["problems"])
    assert ds["strain_warnings"] == 2 and any("strain_warning" in w for w in ds["warnings"])


# ------------------------------------------------------------------------ 5-7 names and conventions
def test_one_probe_naming_scheme():
    from tacsim.probes import PROBE_FORMS, resolve_probe

    assert resolve_probe("dimples:r=4") == ("shape", "dimples:r=4")
    kind, probe = resolve_probe("gantry:dimples")
    assert kind == "probe" and probe.kind == "gantry" and probe.name == "dimples"
    assert resolve_probe("gantry:1")[1].name == resolve_probe("1")[1].name == "dimples"
    kind, probe = resolve_probe("tool:punch")
    assert probe.kind == "tool" and probe.name == "punch"
    assert resolve_probe("letters_t3")[1].obj_idx == 0  # a bare name only one form has
    with pytest.raises(UserError, match="ambiguous: write dimples:PARAMS .* or gantry:dimples"):
        resolve_probe("dimples")
    with pytest.raises(UserError, match="ambiguous: write punch:PARAMS .* or tool:punch"):
        resolve_probe("punch")
    with pytest.raises(UserError, match="unknown form"):
        resolve_probe("nope:r=1")
    for form in ("gantry:NAME|IDX", "tool:NAME", "SHAPE:PARAMS", "mesh file"):
        assert form in PROBE_FORMS


def test_press_help_shows_the_naming_scheme(capsys):
    with pytest.raises(SystemExit):
        main(["press", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "gantry:NAME|IDX" in text and "tool:punch" in text and "--device" in text


def test_auto_shard_size_gives_every_split_enough_shards_for_loader_workers(tmp_path):
    from tacsim.dataset.shards import MIN_SHARDS, DatasetWriter, auto_shard_size, list_shards
    from tacsim.io import encode_jpeg

    assert auto_shard_size(30) == 4 and auto_shard_size(5) == 1 and auto_shard_size(10**6) == 10_000
    assert auto_shard_size(80_001) == 10_000  # FoTa's cap wins: 9 shards
    jpg = encode_jpeg(np.zeros((8, 8, 3), np.uint8), 90)
    w = DatasetWriter(tmp_path, "cnc_x", {}, shard_size=None)
    w.write_chunk(0, [(f"k{i:03d}", "val" if i % 10 == 0 else "train", jpg, {"x_mm": 0.0}) for i in range(50)])
    meta = w.finalize(progress=False)
    assert len(list_shards(tmp_path / "cnc_x/train")) == MIN_SHARDS  # 45 samples -> 6 per shard, 8 shards
    assert len(list_shards(tmp_path / "cnc_x/val")) == 5  # 5 samples: one each
    assert meta["shard_size"] == {"train": 6, "val": 1}


def test_empty_val_split_is_a_warning_for_check_and_a_note_for_t3(tmp_path, monkeypatch):
    """A tiny run can put every sequence in train: check and t3 agree that this is usable (train only)."""
    sys.path.insert(0, str(REPO / "tests"))
    from t3_shards import config, draw, encode, gantry_labels
    from tacsim.dataset.check import check_path
    from tacsim.dataset.shards import DatasetWriter
    from tacsim.t3.config import validate
    from tacsim.t3.train import train

    monkeypatch.setenv("TACSIM_CACHE", str(tmp_path / "cache"))
    rng = np.random.default_rng(0)
    w = DatasetWriter(tmp_path / "data", "cnc_tiny", {})
    samples = []
    for i in range(12):
        lab = gantry_labels(rng, i % 6, "svelte", i)
        samples.append((f"k{i:03d}", "train", encode(draw(i % 6, 0.1, 0.1, 0.5, (48, 64), "svelte", rng)), lab))
    w.write_chunk(0, samples)
    w.finalize(progress=False)
    report = check_path(tmp_path / "data", progress=False)
    assert report["ok"] and any("val/: no samples" in x for x in report["datasets"][0]["warnings"])
    # a classifier fine-tune: what trains does not matter here, and phase I's MAE decoder writes 360 MB per checkpoint
    raw = config(tmp_path / "data", tmp_path / "run", [{"folder": "cnc_tiny", "sensor": "svelte", "task": "cls_cnc"}],
                 phase="finetune", steps=2)
    assert train(validate(raw), quiet=True)["finished"]


def test_one_spelling_for_sensors_and_checkpoints(capsys):
    assert main(["sensors", "--sensor", "svelte", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == ["svelte"] and rows[0]["image_size"] == [320, 240]  # H, W as everywhere
    from tacsim.t3.cli import main as t3

    assert t3(["info"]) == 2 and "--checkpoint DIR" in capsys.readouterr().err


def test_taichi_frontend_patch_keeps_taichi_s_class_body_test():
    """tacsim.taichi_frontend replaces Taichi's `_inside_class` (does a decorator run in a class body?) by a direct
    read of the frame's line: the same answers as Taichi's inspect-based test (a frame at a 'class ...' line, a
    decorated method, a decorated function)."""
    import inspect
    import sys

    from taichi.lang import kernel_impl

    from tacsim import taichi_frontend

    def taichi_s(level):   # Taichi 1.7's test, through inspect
        lines = inspect.getframeinfo(sys._getframe(level))[3]
        return any(p.match(lines[0].strip()) for p in kernel_impl._KERNEL_CLASS_STACKFRAME_STMT_RES)

    seen = []

    def record(f):
        seen.append((taichi_frontend._inside_class(2), taichi_s(2)))
        return f

    class Body:
        @record
        def method(self):
            pass

    @record
    def function():
        pass

    class OneLine: answer = (taichi_frontend._inside_class(1), taichi_s(1))  # noqa: E701  (the line is 'class ...')

    assert OneLine.answer == (True, True)
    assert seen[0][0] == seen[0][1] and seen[1] == (False, False)
    assert kernel_impl._inside_class is taichi_frontend._inside_class


def test_taichi_frontend_asks_has_pytorch_once_with_taichi_s_answer():
    """Every kernel launch asked Taichi's has_pytorch() per array argument (an environment read and an import each
    time); the patch keeps its answer and asks once, for Taichi's launch path and its helpers alike."""
    from taichi.lang import kernel_impl, util

    from tacsim import taichi_frontend  # noqa: F401

    assert kernel_impl.has_pytorch is util.has_pytorch
    assert kernel_impl.has_pytorch() is True and kernel_impl.has_pytorch.__wrapped__() is True
    kernel_impl.has_pytorch()
    assert kernel_impl.has_pytorch.cache_info().misses == 1
