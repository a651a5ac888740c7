"""Issue 10, safety: private Franka URDF (11), names that become paths (12), no writing through links (13), one
run per dataset folder (14), --workers capped (15), one line for OS errors (16), Ctrl-C with workers (19)."""
import os
import re
import signal
import stat
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from tacsim.cli import main as tacsim
from tacsim.errors import UserError

REPO = Path(__file__).resolve().parents[1]


def test_franka_urdf_is_private_verified_and_never_taken_from_the_shared_temp_dir(tmp_path):
    from tacsim.protocols import franka_robot

    path = franka_robot.derived_urdf(0.001)
    folder = path.parent
    assert folder != Path(tempfile.gettempdir()) and stat.S_IMODE(folder.stat().st_mode) == 0o700
    good = path.read_bytes()
    # tampering with our own copy (the issue's attack: the sensor joints' z edited) is undone on the next use
    path.write_bytes(good.replace(b"panda_left_sensor_joint", b"panda_left_sensor_joint_x"))
    assert franka_robot.derived_urdf(0.001) == path and path.read_bytes() == good
    # a link put in its place is replaced, not followed
    victim = tmp_path / "victim.txt"
    victim.write_text("keep")
    path.unlink()
    path.symlink_to(victim)
    assert franka_robot.derived_urdf(0.001).read_bytes() == good and victim.read_text() == "keep"


def test_sensor_name_that_is_a_path_is_refused(tmp_path, capsys):
    spec = yaml.safe_load((REPO / "sensors/specs/mini.yaml").read_text())
    spec["name"] = "x/../../../escaped"
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(spec))
    out = tmp_path / "a" / "b" / "c"
    before = sorted(p for p in tmp_path.rglob("*"))
    assert tacsim(["preview", "--sensor", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not usable as a file name" in err[0]
    assert sorted(p for p in tmp_path.rglob("*")) == before
    from tacsim.dataset.shards import DatasetWriter

    for name in ("../up", ".hidden", "a/b", "..", ""):
        with pytest.raises(UserError, match="not usable as a file name"):
            DatasetWriter(tmp_path, name, {})


def _unfinished(root, name="cnc_x"):
    from tacsim.dataset.shards import DatasetWriter
    from tacsim.io import encode_jpeg

    w = DatasetWriter(root, name, {"seed": 1})
    w.write_chunk(0, [("k0", "train", encode_jpeg(np.zeros((8, 8, 3), np.uint8), 90), {"x_mm": 0.0})])
    return w


def test_links_inside_a_dataset_folder_are_never_written_through(tmp_path):
    from tacsim.dataset.shards import DatasetWriter

    target = tmp_path / "precious"
    target.mkdir()
    (target / "data-000000.tar").write_bytes(b"someone else's shard")
    (target / "data-000001.tar").write_bytes(b"another")
    root = tmp_path / "out"
    w = _unfinished(root)
    (w.dir / "train").symlink_to(target)  # the case: a symlinked train/ after a killed run
    for overwrite in (False, True):
        with pytest.raises(UserError, match="symbolic link"):
            DatasetWriter(root, "cnc_x", {"seed": 1}, overwrite=overwrite)
    assert sorted(p.name for p in target.iterdir()) == ["data-000000.tar", "data-000001.tar"]
    assert (target / "data-000000.tar").read_bytes() == b"someone else's shard"
    # the dataset folder itself a link
    linked = tmp_path / "out2"
    linked.mkdir()
    (linked / "cnc_x").symlink_to(target)
    with pytest.raises(UserError, match="symbolic link"):
        DatasetWriter(linked, "cnc_x", {"seed": 1}, overwrite=True)
    assert len(list(target.iterdir())) == 2


def test_second_run_on_the_same_dataset_folder_says_in_use(tmp_path, capsys):
    from tacsim.dataset.lock import DatasetLock

    lock = DatasetLock(tmp_path, "cnc_mini")
    try:
        with pytest.raises(UserError, match=f"in use by pid {os.getpid()}"):
            DatasetLock(tmp_path, "cnc_mini")
        assert tacsim(["generate", "--sensor", "mini", "-n", "2", "--out", str(tmp_path)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert f"in use by pid {os.getpid()}" in err[-1] and "Traceback" not in "".join(err)
    finally:
        lock.release()
    assert not (tmp_path / ".cnc_mini.lock").exists()
    DatasetLock(tmp_path, "cnc_mini").release()  # free again once released
    assert not (tmp_path / "cnc_mini").exists()  # the refused run wrote nothing


def test_workers_are_capped_to_the_machine(capsys):
    from tacsim.dataset.generate import worker_cap

    cores = len(os.sched_getaffinity(0))
    assert worker_cap(1) == 1
    capped = worker_cap(64)
    assert 1 <= capped <= min(cores, 64)
    assert "--workers 64: using" in capsys.readouterr().err
    assert worker_cap(4, mem_per_worker_gb=1e9) == 1  # memory for one worker only


def test_out_that_is_a_file_is_one_line(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert tacsim(["generate", "--sensor", "mini", "-n", "2", "--out", str(f)]) == 2
    assert tacsim(["press", "--sensor", "mini", "--force", "1", "--out", str(f / "p.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) >= 2 and all(line.startswith(("error:", "[Taichi]")) for line in err)
    assert f.read_text() == "x"


@pytest.mark.slow  # starts a generate process and its 2 workers
def test_ctrl_c_with_workers_is_one_line_and_exit_130(small_spec, tmp_path):
    path = small_spec
    # 40 chunks of one analytic probe (no meshes to build in each process): after the first, ~8 s of work for the
    # 2 workers is left when Ctrl-C comes 0.5 s later; progress lines every 0.2 s say when the first is done
    cmd = [sys.executable, "-m", "tacsim", "generate", "--sensor", str(path), "--probe", "sphere:r=2", "-n", "1000",
           "--workers", "2", "--out", str(tmp_path / "out")]
    env = dict(os.environ, OMP_NUM_THREADS="1", TACSIM_PROGRESS_SECONDS="0.2")
    # the child gets SIGINT's default action, as from a terminal: an ignored SIGINT is inherited through exec, and
    # a test run may have left it ignored in this process (Python then never raises KeyboardInterrupt)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    # Ctrl-C once the workers have finished a chunk (so they are surely running): its progress line says so
    lines, started = [], threading.Event()

    def read_stderr():
        for line in proc.stderr:
            lines.append(line)
            if re.search(r"\b[1-9]\d*/\d+ chunk", line):
                started.set()

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    assert started.wait(240), "".join(lines)
    time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the whole process group
    proc.wait(timeout=120)
    reader.join(timeout=30)
    err = "".join(lines)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert err.strip().splitlines()[-1].startswith("interrupted")


def test_unwritable_out_is_one_line(capsys):
    """(Tests run as root here, so chmod cannot make a folder read-only: /proc refuses any new file.)"""
    for argv in (["generate", "--sensor", "mini", "-n", "2", "--out", "/proc/tacsim_x"],
                 ["press", "--sensor", "mini", "--force", "1", "--out", "/proc/tacsim_x/p.png"],
                 ["preview", "--sensor", "mini", "--out", "/proc/tacsim_x"]):
        assert tacsim(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and "/proc/tacsim_x" in err[0], err
