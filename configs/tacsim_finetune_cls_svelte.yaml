# Small CPU fine-tuning of the probe classifier on tacsim Svelte data, from pre-training II: encoder and trunk
# frozen for the first 50 steps (the head settles), then everything trains, the head at half the trunk's lr.
# model.init is phase II's checkpoint (t3 pretrain with tacsim_pretrain_mae.yaml, then tacsim_pretrain_multitask.yaml);
# without it, fine-tune from scratch with --set model.init=null.
#   t3 finetune --config configs/tacsim_finetune_cls_svelte.yaml [--set model.init=null]
#   t3 eval --config configs/tacsim_finetune_cls_svelte.yaml --checkpoint runs/tacsim_finetune_cls_svelte/final
run:
  name: tacsim_finetune_cls_svelte
  out_dir: runs/tacsim_finetune_cls_svelte
model:
  size: tiny
  img_size: 64
  init: runs/tacsim_pretrain_multitask/final
data:
  root: ${TACSIM_DATA:-out/data}
  batch_size: 32
  workers: 2
  datasets:
    - {folder: "*svelte*", sensor: svelte, task: cls_cnc}
augment:
  crop_scale: [0.5, 1.0]
train:
  phase: finetune
  steps: 200
  lr: 1.0e-3
  weight_decay: 0.05
  warmup_steps: 10
  freeze_encoder: true
  freeze_trunk: true
  unfreeze_at: 50
  nontrunk_lr_scale: 0.5
  precision: bf16
  checkpoint_every: 100
  eval_every: 0
  eval_batches: null
  log_every: 5
  export_original: true
