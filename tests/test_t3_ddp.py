"""Two-process DDP on CPU (gloo): the ranks read different samples, pick the same decoder each step, and
their weights stay identical."""
import os
import socket

import pytest
import torch
import torch.multiprocessing as mp

from t3_shards import config, write_dataset


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rank(rank, world, port, raw, out, cache):
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank), LOCAL_WORLD_SIZE=str(world),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), TACSIM_CACHE=cache)
    import torch.distributed as dist

    from tacsim.t3.config import validate
    from tacsim.t3.train import Trainer

    trainer = Trainer(validate(raw), quiet=True)
    seen = []
    original = trainer._take

    def take(it):   # record which samples this rank trained on
        batch = original(it)
        seen.append((batch["dataset"], batch["batch"]))
        return batch

    trainer._take = take
    summary = trainer.run()
    torch.save({"state": trainer.model.state_dict(), "seen": seen, "losses": summary["losses"],
                "indices": [trainer.sampler.batch_size, trainer.dist.world]}, os.path.join(out, f"rank{rank}.pt"))
    dist.destroy_process_group()


@pytest.mark.slow  # two processes, each starts torch
def test_two_process_ddp_keeps_weights_identical(tmp_path):
    root = tmp_path / "data"
    write_dataset(root, "gantry_svelte", "svelte", n_train=32, n_val=8, seed=1)
    write_dataset(root, "gantry_mini", "mini", n_train=32, n_val=8, seed=2)
    raw = config(root, tmp_path / "run", [
        {"folder": "gantry_svelte", "sensor": "svelte", "task": "cls_cnc"},
        {"folder": "gantry_mini", "sensor": "mini", "task": "pose_estimation_3d"}], phase="multitask", steps=4,
        grad_accum=2)
    raw["data"]["batch_size"] = 2
    # the ranks fork from a fork server that imported the trainer once (spawn: each rank imported torch, timm and
    # torchvision itself, ~10 s of CPU apiece); a fork server, unlike a fork of this process, holds no OpenMP pool
    # (t3/data/batches.py). One already running here (a loader's) only leaves the trainer for each rank to import.
    mp.get_context("forkserver").set_forkserver_preload(["tacsim.t3.train.trainer", "t3_shards", __name__])
    mp.start_processes(_rank, args=(2, _free_port(), raw, str(tmp_path), str(tmp_path / "cache")), nprocs=2,
                       join=True, start_method="forkserver")
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt", weights_only=False) for r in (0, 1))
    assert r0["seen"] == r1["seen"]                  # the same dataset (decoder) at every micro-step
    assert len({d for d, _ in r0["seen"]}) == 2      # and both decoders were trained
    assert r0["losses"] != r1["losses"]              # on different samples (per-rank losses differ)
    for k, v in r0["state"].items():
        if "running_" in k or "num_batches_tracked" in k:
            continue                                 # BatchNorm statistics are per rank (synced at forward)
        assert torch.equal(v, r1["state"][k]), k
    assert (tmp_path / "run" / "final" / "model.safetensors").exists()
