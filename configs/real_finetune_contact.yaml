# Fine-tune the tacsim-pretrained T3-tiny (`make pretrain` -> runs/tacsim_phase2/final) on your own real frames:
# contact location and radius (x_mm, y_mm, contact_radius_mm) from a dataset `tacsim import` made. The settings
# are bench/bench_transfer.py's phase II cell (150 steps at lr 3e-5: a larger lr undoes the pre-training; batch 8,
# the raw frame as phase II saw it, mild colour jitter, no crops or flips: locations are labels); phase II's
# contact_xyr head and its normalisation carry over (norm_from: init).
#   tacsim import my_frames --sensor mini_nomarkers --out out/real
#   t3 finetune --config configs/real_finetune_contact.yaml --set data.datasets.0.folder=real_my_frames \
#       --set data.datasets.0.sensor=mini_nomarkers
#   t3 eval --config configs/real_finetune_contact.yaml --checkpoint runs/real_finetune_contact/final [same --set]
# The sensor must be one the checkpoint has an encoder for (gelsight_r15, mini_nomarkers, wedge, svelte, digit;
# model.sensor_map maps another name to one of them, e.g. --set model.sensor_map.mini=mini_nomarkers).
run:
  name: real_finetune_contact
  out_dir: runs/real_finetune_contact
model:
  size: tiny
  img_size: 64
  init: runs/tacsim_phase2/final
  decoders:
    contact_xyr: {type: reg, out: 3}
data:
  root: ${TACSIM_REAL_DATA:-out/real}
  batch_size: 8
  workers: 0
  background: none
  datasets:
    - {folder: real_frames, sensor: mini_nomarkers, task: contact_xyr, label: contact_xyr, norm_from: init}
augment:
  random_crop: false
  flips: false
  jitter: {brightness: 0.1, contrast: 0.1, saturation: 0.1, hue: 0.02}
train:
  phase: finetune
  steps: 150
  lr: 3.0e-5
  weight_decay: 0.05
  warmup_steps: 15
  precision: bf16
  checkpoint_every: 150
  eval_every: 0
  eval_batches: null
  log_every: 30
