# Fine-tuning (paper, Sec. "Fine-tuning" / Fig. 4a): probe classification (6 probes) on GelSight Wedge gantry
# data, from pre-training II. Set model.init to runs/fota_pretrain_mae/final (phase I) or null (scratch)
# for the paper's three training schemes; t3 eval prints top-1/top-5 on the val split.
#   t3 finetune --config configs/fota_finetune_cnc_wedge.yaml
run:
  name: fota_finetune_cnc_wedge
  out_dir: runs/fota_finetune_cnc_wedge
model:
  size: medium
  img_size: 224
  init: runs/fota_pretrain_multitask/final
data:
  root: ${FOTA_ROOT:-data/FoundationTactile}
  batch_size: 64
  workers: 8
  datasets:
    - {folder: cnc/cnc_Wedge, sensor: wedge, task: cls_cnc}
train:
  phase: finetune
  steps: 10000
  lr: 1.0e-4
  weight_decay: 0.1
  eps: 1.0e-6
  warmup_steps: 200
  freeze_encoder: false
  freeze_trunk: false
  unfreeze_at: null          # e.g. freeze both and unfreeze at step 2000 (the original's scheduled unfreeze)
  nontrunk_lr_scale: 1.0
  precision: bf16
  checkpoint_every: 1000
  eval_every: 750
  eval_batches: null         # the whole val split
  export_original: true      # also write runs/.../final_original/ in the released t3_<size>/ layout
