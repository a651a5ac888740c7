# The T3 experiments of the paper (section 5) on tacsim data, at three scales. `experiments/run.py` reads this
# file; every run is a T3 config written under OUT/configs/ and run by the project's `t3 pretrain/finetune/eval`.
#
#   quick    (QUICK=1 make experiments): the whole pipeline end to end, <= 15 min on 2 idle cores; too short for
#            the numbers to mean much
#   default  (make experiments): <= 90 min on 2 idle cores with native bf16 (AMX or AVX512-BF16); ~2x that in fp32
#   gpu      (python experiments/run.py --scale gpu): paper-like sizes (224 px, thousands of steps) for one GPU

data:
  gantry: [mini, wedge, densetact, svelte]    # pre-training sensors: flat with markers, flat, dome, finger
  zero_shot: digit                            # a sensor left out of all pre-training
  zero_shot_encoder: wedge                    # the pre-trained encoder it is mapped to (model.sensor_map)
  franka: {sensor: mini, tools: [screwdriver]}

# the three held-out sensor-task pairs: fine-tuned, never in pre-training II
held_out:
  - {name: cls_wedge, folder: cnc_wedge, sensor: wedge, task: cls_cnc}
  - {name: pose3_svelte, folder: cnc_svelte, sensor: svelte, task: pose_estimation_3d, pair_within: obj_idx}
  - {name: pose6_mini, folder: "*_Mini_Mini_*", sensor: mini, task: pose_estimation_6d_mini, pair_within: trajectory}

# pre-training I: the MAE objective (t3/model.py). loss print: each masked patch weighs its own print (the
# difference images are mostly flat: the paper's per-patch-normalised loss spends itself on camera noise there);
# masking print: half of each print's patches stay visible (at 64-96 px a print of a few patches is otherwise
# hidden whole by 80 % masking, and the model learns to predict the flat level). paper / random: the paper's.
mae_loss: print
mae_masking: print
# mae_locate: W adds the label-free print-locating pretext (decoder option locate, configs/README.md), as in the
# recipe of `make pretrain` (0: the print MAE alone, REPORT.md of 2026-12-22)
mae_locate: 3

# pre-training II (multi-task): the other sensor-task pairs, and labels only a simulator gives for free
# (contact location and radius, normal force) on every pre-training sensor
multitask:
  - {folder: cnc_mini, sensor: mini, task: contact_xyr}
  - {folder: cnc_densetact, sensor: densetact, task: contact_xyr}
  - {folder: cnc_svelte, sensor: svelte, task: contact_xyr}
  - {folder: cnc_wedge, sensor: wedge, task: contact_xyr}
  - {folder: cnc_mini, sensor: mini, task: force}
  - {folder: cnc_wedge, sensor: wedge, task: force}
  - {folder: cnc_mini, sensor: mini, task: cls_cnc}
  - {folder: cnc_densetact, sensor: densetact, task: cls_cnc}
  - {folder: cnc_svelte, sensor: svelte, task: cls_cnc}
  - {folder: cnc_mini, sensor: mini, task: pose_estimation_3d, pair_within: obj_idx}
  - {folder: cnc_densetact, sensor: densetact, task: pose_estimation_3d, pair_within: obj_idx}
  - {folder: cnc_wedge, sensor: wedge, task: pose_estimation_3d, pair_within: obj_idx}

scales:
  quick:
    gantry_frames: 240            # per sensor (80% train, 20% val by press sequence)
    franka_frames: 120            # steps per side (6 trajectories of 20; 2 land in val at seed 0)
    img_size: 64
    size: tiny
    batch_size: 32
    lr: 1.0e-3
    mae_steps: 50
    multitask_steps: 50
    finetune_steps: 20
    seeds: [0, 1, 2]              # the main comparison
    side_seeds: 1                 # seeds of the label curve, masking sweep and few-shot runs
    label_counts: [50, 150]       # label-count curve on the first held-out pair
    mask_sweep: [0.25, 0.5, 0.8, 0.9]
    sweep_mae_steps: 20           # MAE steps of each sweep arm
    few_shot: 50                  # labels for the zero-shot sensor's few-shot fine-tune
    small: true                   # tiny vs small on the first held-out pair
    size_pretrained: false        # ... from scratch only (an MAE of the other size too when true)
    resolution_probe: [64, 96]    # cls_cnc from scratch at these input sizes (is it learnable?)
    workers: 1
    background: median            # data.background of every run (none = the paper's raw input)
  default:
    # measured end to end (data + 49 t3 runs): 71.6 min in bf16 on the 2-core AVX512-BF16 VM (2026-12-25); 69 min
    # in bf16 on a 2-core AMX VM (2026-12-17); 135 min in fp32 on a 2-core AVX2 VM (2026-12-22): over the 90 there
    gantry_frames: 1500
    franka_frames: 300
    img_size: 96
    size: tiny
    batch_size: 32
    lr: 1.0e-3
    mae_steps: 500
    multitask_steps: 1200          # 400 left cls_cnc at chance in phase II (67 steps per dataset; measured)
    finetune_steps: 200
    seeds: [0, 1, 2]
    side_seeds: 1
    label_counts: [100, 500]
    mask_sweep: [0.25, 0.5, 0.8, 0.9]
    sweep_mae_steps: 150
    few_shot: 100
    small: true
    size_pretrained: false
    resolution_probe: [64, 96, 128]
    workers: 1
    background: median
  gpu:
    gantry_frames: 10000
    franka_frames: 2000
    img_size: 224
    size: small
    batch_size: 64
    lr: 2.0e-4
    mae_steps: 20000
    multitask_steps: 20000
    finetune_steps: 2000
    seeds: [0, 1, 2]
    side_seeds: 3
    label_counts: [100, 500, 2000]
    mask_sweep: [0.25, 0.5, 0.8, 0.9]
    sweep_mae_steps: 20000
    few_shot: 200
    small: true
    size_pretrained: true
    resolution_probe: [112, 224]
    workers: 6
    background: median
