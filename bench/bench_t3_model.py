"""Model-only training speed of T3 (no data loading): images/s of one optimisation step (forward, backward, AdamW)
for a classification step and an MAE step, fp32 and bf16 autocast, plus an fp32 matmul GFLOP/s for scale and the
time of the AdamW step alone with torch's three CPU kernels (default single-tensor, foreach, fused).

    .venv/bin/python bench/bench_t3_model.py [--size tiny] [--batch 32] [--img 224] [--steps 3] [--repeats 4]

Each figure is the best of --repeats timed runs of --steps steps (after 2 warm-up steps), the runs taken round-robin
over the four configurations; the load average is printed because shared CPUs make single runs noisy."""
import argparse
import os
import time

import torch

from tacsim.t3.model import build_t3

DECODERS = {"cls": {"type": "cls", "out": 6}, "mae": {"type": "mae"}}


def matmul_gflops(n=4096, repeats=3) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b  # warm-up
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t)
    return 2 * n ** 3 / best / 1e9


def task_params(model, task):
    """The parameters one step of `task` trains: encoder, trunk and that task's decoder (frozen ones excluded)."""
    return [p for n, p in model.named_parameters() if p.requires_grad and
            (not n.startswith("decoders.") or n.startswith(f"decoders.{task}."))]


def adamw_ms(params, impl: str, repeats=3) -> float:
    """Best wall time of one AdamW step alone (random gradients) with torch's default, foreach or fused kernel."""
    kwargs = {"default": {}, "foreach": {"foreach": True}, "fused": {"fused": True}}[impl]
    for p in params:
        p.grad = torch.randn_like(p)
    opt = torch.optim.AdamW(params, lr=1e-4, **kwargs)
    opt.step()
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        opt.step()
        best = min(best, time.perf_counter() - t)
    for p in params:
        p.grad = None
    return 1000 * best


def make_step(model, task, batch, img, bf16, fused):
    """One training step of `task` on a fixed random batch (its own AdamW), as a closure."""
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(batch, 3, img, img, generator=gen)
    y = torch.randint(0, 6, (batch,), generator=gen)
    opt = torch.optim.AdamW(task_params(model, task), lr=1e-4, **({"fused": True} if fused else {}))

    def one_step():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = model(x, "wedge", task, mask_ratio=0.8)
            loss = out["loss"] if task == "mae" else torch.nn.functional.cross_entropy(out["pred"].float(), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return one_step


def _load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="tiny")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--img", type=int, default=224)
    ap.add_argument("--steps", type=int, default=3, help="timed steps per run")
    ap.add_argument("--repeats", type=int, default=4, help="runs per configuration (round-robin; best kept)")
    ap.add_argument("--adamw", choices=["fused", "default"], default="fused",
                    help="AdamW kernel for the step table (fused: torch's fused CPU kernel, much faster here)")
    args = ap.parse_args()
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, load average before: {_load()}")
    print(f"fp32 {4096}x{4096} matmul: {matmul_gflops():.0f} GFLOP/s")
    model = build_t3(args.size, ["wedge"], DECODERS, img_size=args.img).train()
    print(f"\nAdamW step alone (ms), {args.size}: parameters trained by one step of each task")
    print(f"{'step':<6} {'params':>8} {'default':>8} {'foreach':>8} {'fused':>8}")
    for task in ("cls", "mae"):
        params = task_params(model, task)
        ms = [adamw_ms(params, impl) for impl in ("default", "foreach", "fused")]
        print(f"{task:<6} {sum(p.numel() for p in params) / 1e6:7.1f}M " + " ".join(f"{v:8.0f}" for v in ms))
    configs = [(task, bf16) for task in ("cls", "mae") for bf16 in (False, True)]
    steps = {c: make_step(model, c[0], args.batch, args.img, c[1], args.adamw == "fused") for c in configs}
    best = {c: float("inf") for c in configs}
    for c in configs:  # warm-up (allocator, oneDNN kernels, optimizer state)
        for _ in range(2):
            steps[c]()
    # round-robin over the configurations, so a burst of load from other jobs hits all of them, not one
    for _ in range(args.repeats):
        for c in configs:
            t = time.perf_counter()
            for _ in range(args.steps):
                steps[c]()
            best[c] = min(best[c], (time.perf_counter() - t) / args.steps)
    print(f"\nT3-{args.size}, batch {args.batch}, {args.img}x{args.img}, model-only train step "
          f"(forward + backward + {args.adamw} AdamW), best of {args.repeats} runs x {args.steps} steps")
    print(f"{'step':<6} {'precision':<14} {'images/s':>9} {'ms/step':>9}")
    for task, bf16 in configs:
        sec = best[(task, bf16)]
        print(f"{task:<6} {'bf16 autocast' if bf16 else 'fp32':<14} {args.batch / sec:9.1f} {1000 * sec:9.0f}")
    print(f"fp32 {4096}x{4096} matmul again: {matmul_gflops():.0f} GFLOP/s; load average after: {_load()}")


if __name__ == "__main__":
    main()
