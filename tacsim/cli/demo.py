"""The README's main job (`make demo`): generate small gantry datasets for two sensors, check them, render the
preview gallery, then a short T3 run on the generated data (`tacsim.t3.studies.demo`: MAE pre-training, then fine-tuning
a 3D pose head on one sensor from the MAE weights and from scratch, compared on the held-out split), and last
the real task: 8 real R1.5 presses fine-tuned from scratch and from the tacsim-pretrained checkpoint of `make
pretrain` when there is one (`tacsim.t3.studies.transfer.demo_verdict`; without it, the line says how to make it).

Environment knobs (defaults in brackets): TACSIM_DEMO_OUT [out/demo], TACSIM_DEMO_FRAMES [600],
TACSIM_DEMO_WORKERS [2], TACSIM_DEMO_SENSORS ["svelte mini"], TACSIM_DEMO_T3 [1: run the T3 part],
TACSIM_PRETRAINED [runs/tacsim_phase2/final].
"""
import os
import sys
import time


def main():
    from tacsim.cli import main as tacsim_main

    out = os.environ.get("TACSIM_DEMO_OUT", "out/demo")
    frames = os.environ.get("TACSIM_DEMO_FRAMES", "600")
    workers = os.environ.get("TACSIM_DEMO_WORKERS", "2")
    sensors = os.environ.get("TACSIM_DEMO_SENSORS", "svelte mini").split()
    data = os.path.join(out, "data")
    t0 = time.perf_counter()

    def step(title, argv):
        print(f"\n== {title}: tacsim {' '.join(argv)}", flush=True)
        rc = tacsim_main(argv)
        if rc:
            sys.exit(rc)

    for s in sensors:
        marker = os.path.join(data, f"cnc_{s}", "metadata.json")
        if os.path.exists(marker):
            print(f"\n== cnc_{s} already generated in {data} (delete it to regenerate)")
            continue
        step(f"generate {s}", ["generate", "--sensor", s, "--probes", "6", "-n", frames, "--out", data,
                               "--workers", workers, "--seed", "0"])
    step("check", ["check", data])
    step("preview gallery", ["preview", "--sensor", *sensors, "--out", os.path.join(out, "preview")])
    print(f"\ngeneration part took {time.perf_counter() - t0:.0f} s")
    if os.environ.get("TACSIM_DEMO_T3", "1") != "0":
        import shutil

        from tacsim.t3.studies.demo import run_demo

        t3_out = os.path.join(out, "t3")
        shutil.rmtree(t3_out, ignore_errors=True)  # the demo's own runs: start them afresh on every demo
        run_demo(data, t3_out)
        from tacsim.t3.studies.transfer import demo_verdict

        demo_verdict(os.environ.get("TACSIM_PRETRAINED", "runs/tacsim_phase2/final"), os.path.join(out, "transfer"))
    print(f"\ndemo done in {time.perf_counter() - t0:.0f} s; outputs under {out}/")


if __name__ == "__main__":
    main()
