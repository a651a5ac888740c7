# Phase II of the tacsim-pretrained T3-tiny (`make pretrain`), from phase I: multi-task pre-training on the
# labels only a simulator gives for free, across five sensors (gantry) and two Franka fingertips:
#   contact_xyr   contact location and radius (x_mm, y_mm, radius of a disc of the contact area) -- the real
#                 task of bench/bench_transfer.py, so its head transfers
#   force         normal force (N)            depth   indentation depth (mm)
#   cls_cnc       the six gantry probes       dense_uz   the indentation uz at every pixel (mm; a per-patch head)
#   pose_estimation_6d_<sensor>   Franka: the relative 6D pose of two frames
# Batch shares: equal per entry times `weight` (contact 4, dense 2, the rest 1; the calibration ball of the two
# sensors with real data, ball/, 12 each: 26 % of the batches go to those two, 70 % to the contact head). 32 pairs at equal shares and lr 1e-3 learnt nothing in 1,000 steps (every regression at its
# baseline; one pair alone learns in 200): each pair needs hundreds of batches. 8,000 steps (3,000 until
# 2026-12-24): at 3,000 the wedge, svelte and digit heads stayed at their baselines (wedge contact 5.94 mm against
# 6.67); at 8,000 the wedge and digit learn (wedge spheres 3.88 mm, R1.5 ball 0.65 mm, was 1.76). No crops or
# flips: locations are labels.
#   t3 pretrain --config configs/pretrain/phase2_multitask.yaml
run:
  name: tacsim_phase2
  out_dir: runs/tacsim_phase2
model:
  size: tiny
  img_size: 64
  init: runs/tacsim_phase1/final
  decoders:
    contact_xyr: {type: reg, out: 3}
    force: {type: reg, out: 1}
    depth: {type: reg, out: 1}
    dense_uz: {type: dense, out: 1}
data:
  root: ${TACSIM_PRETRAIN_DATA:-out/pretrain/data}
  background: none     # the raw frame: contact location on the R1.5 ball, 600 steps: 0.74 mm raw, 1.10 median-subtracted
  batch_size: 32
  workers: 1
  weighting: equal
  datasets:
    - {folder: "gantry/cnc_gelsight_r15", sensor: gelsight_r15, task: contact_xyr, label: contact_xyr, name: gantry_gelsight_r15_xyr, weight: 4.0}
    - {folder: "spheres/cnc_gelsight_r15", sensor: gelsight_r15, task: contact_xyr, label: contact_xyr, name: spheres_gelsight_r15_xyr, weight: 4.0}
    - {folder: "spheres/cnc_gelsight_r15", sensor: gelsight_r15, task: force, label: force, name: spheres_gelsight_r15_force}
    - {folder: "gantry/cnc_gelsight_r15", sensor: gelsight_r15, task: depth, label: depth, name: gantry_gelsight_r15_depth}
    - {folder: "gantry/cnc_gelsight_r15", sensor: gelsight_r15, task: cls_cnc, name: gantry_gelsight_r15_cls}
    - {folder: "spheres/cnc_gelsight_r15", sensor: gelsight_r15, task: dense_uz, label: {field: uz, kind: dense}, weight: 2.0, name: spheres_gelsight_r15_uz}
    - {folder: "ball/cnc_gelsight_r15", sensor: gelsight_r15, task: contact_xyr, label: contact_xyr, name: ball_gelsight_r15_xyr, weight: 12.0}
    - {folder: "gantry/cnc_mini_nomarkers", sensor: mini_nomarkers, task: contact_xyr, label: contact_xyr, name: gantry_mini_nomarkers_xyr, weight: 4.0}
    - {folder: "spheres/cnc_mini_nomarkers", sensor: mini_nomarkers, task: contact_xyr, label: contact_xyr, name: spheres_mini_nomarkers_xyr, weight: 4.0}
    - {folder: "spheres/cnc_mini_nomarkers", sensor: mini_nomarkers, task: force, label: force, name: spheres_mini_nomarkers_force}
    - {folder: "gantry/cnc_mini_nomarkers", sensor: mini_nomarkers, task: depth, label: depth, name: gantry_mini_nomarkers_depth}
    - {folder: "gantry/cnc_mini_nomarkers", sensor: mini_nomarkers, task: cls_cnc, name: gantry_mini_nomarkers_cls}
    - {folder: "spheres/cnc_mini_nomarkers", sensor: mini_nomarkers, task: dense_uz, label: {field: uz, kind: dense}, weight: 2.0, name: spheres_mini_nomarkers_uz}
    - {folder: "ball/cnc_mini_nomarkers", sensor: mini_nomarkers, task: contact_xyr, label: contact_xyr, name: ball_mini_nomarkers_xyr, weight: 12.0}
    - {folder: "gantry/cnc_wedge", sensor: wedge, task: contact_xyr, label: contact_xyr, name: gantry_wedge_xyr, weight: 4.0}
    - {folder: "spheres/cnc_wedge", sensor: wedge, task: contact_xyr, label: contact_xyr, name: spheres_wedge_xyr, weight: 4.0}
    - {folder: "spheres/cnc_wedge", sensor: wedge, task: force, label: force, name: spheres_wedge_force}
    - {folder: "gantry/cnc_wedge", sensor: wedge, task: depth, label: depth, name: gantry_wedge_depth}
    - {folder: "gantry/cnc_wedge", sensor: wedge, task: cls_cnc, name: gantry_wedge_cls}
    - {folder: "spheres/cnc_wedge", sensor: wedge, task: dense_uz, label: {field: uz, kind: dense}, weight: 2.0, name: spheres_wedge_uz}
    - {folder: "gantry/cnc_svelte", sensor: svelte, task: contact_xyr, label: contact_xyr, name: gantry_svelte_xyr, weight: 4.0}
    - {folder: "spheres/cnc_svelte", sensor: svelte, task: contact_xyr, label: contact_xyr, name: spheres_svelte_xyr, weight: 4.0}
    - {folder: "spheres/cnc_svelte", sensor: svelte, task: force, label: force, name: spheres_svelte_force}
    - {folder: "gantry/cnc_svelte", sensor: svelte, task: depth, label: depth, name: gantry_svelte_depth}
    - {folder: "gantry/cnc_svelte", sensor: svelte, task: cls_cnc, name: gantry_svelte_cls}
    - {folder: "spheres/cnc_svelte", sensor: svelte, task: dense_uz, label: {field: uz, kind: dense}, weight: 2.0, name: spheres_svelte_uz}
    - {folder: "gantry/cnc_digit", sensor: digit, task: contact_xyr, label: contact_xyr, name: gantry_digit_xyr, weight: 4.0}
    - {folder: "spheres/cnc_digit", sensor: digit, task: contact_xyr, label: contact_xyr, name: spheres_digit_xyr, weight: 4.0}
    - {folder: "spheres/cnc_digit", sensor: digit, task: force, label: force, name: spheres_digit_force}
    - {folder: "gantry/cnc_digit", sensor: digit, task: depth, label: depth, name: gantry_digit_depth}
    - {folder: "gantry/cnc_digit", sensor: digit, task: cls_cnc, name: gantry_digit_cls}
    - {folder: "spheres/cnc_digit", sensor: digit, task: dense_uz, label: {field: uz, kind: dense}, weight: 2.0, name: spheres_digit_uz}
    - {folder: "franka/screwdriver_Mini_nomarkers_Mini_nomarkers_init_pose_0_labeled_*", sensor: mini_nomarkers, task: pose_estimation_6d_mini_nomarkers, name: franka_mini_nomarkers_pose}
    - {folder: "franka/screwdriver_Wedge_Wedge_init_pose_0_labeled_*", sensor: wedge, task: pose_estimation_6d_wedge, name: franka_wedge_pose}
augment:
  random_crop: false
  flips: false
  jitter: {brightness: 0.1, contrast: 0.1, saturation: 0.1, hue: 0.02}
train:
  phase: multitask
  steps: 8000
  lr: 5.0e-4
  weight_decay: 0.05
  warmup_steps: 50
  precision: bf16
  checkpoint_every: 1000
  eval_every: 2000
  eval_batches: 4
  log_every: 20
