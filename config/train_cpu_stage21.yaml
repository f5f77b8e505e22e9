# Stage 21 (issue 11): stage 14's recipe (384 px, rotation 15 degrees) with the augmentation
# weakened. The shipped model fits its own training drives little better than the held-out ones
# (PSDet positions 0.906 / 0.892 on five training drives against 0.874 / 0.870): it underfits.
# Heavy augmentation can cause that as well as capacity can; this run tells them apart: no random
# erasing, blur a tenth of the time, crops of 0.85 to 1 of the area, the colour jitter halved.
#   labcl_train --config config/train_cpu_stage21.yaml --out runs/stage21 --threads 2 \
#       --init checkpoints/labcl_light_mixed/last.pt   # stage 7's last.pt
# From stage 7's last.pt, 5 epochs, 4 at 1e-4 then 1 at 1e-5, a fresh seed.
model:
  backbone: light
  input_size: 384
  output_stride: 16          # 384 / 16 = G 24
  feature_channels: 128
  projector_hidden: 256
  projector_out: 128
  prototype_hidden: 256
backbone_weights: null
epochs: 5
batch_size: 8
lr: 1.0e-4
lr_decay_at: [0.8]       # round(0.8 x 5) = 4: epoch 5 at 1e-5
lr_decay_factor: 0.1
seed: 21
workers: 0
device: cpu
amp: true
cache_images: true
cache_scale: 1.25
steps_per_epoch: 250
ema_decay: 0.998          # validate, keep and ship the weights' moving average
data:
  - {path: data_synth, format: ps2, weight: 0.5, unlabelled_border: 0.0666667}   # 40 px of 600
  - {path: ../shared/psdet, format: psdet, weight: 0.5, max_val_images: 100, pseudo_directions: true}   # 100 per validation drive
loss:
  temperature: 0.1
  weights: {cl_sh: 1.0, cl_id: 1.0, a_id: 10.0, lc_sh: 1.0, lc_id: 100.0, reg: 4.0}
  contrastive: true
  hard_negatives: true
  further_attraction: true
  hard_negative_fraction: 0.02
  bank_size: 256
  background_anchors: null   # every cell is contrasted (8 x 2 x 256 = 4,096 anchors), as in the paper
  denominator: bcl           # BCL's form: the anchor's own exp(1/tau) self term teaches nothing
augment:
  rotation_deg: 15.0        # upright test images: a small turn, no half turn
  crop_scale: [0.85, 1.0]
  crop_ratio: [0.8, 1.25]
  blur_prob: 0.1
  blur_sigma: [0.1, 1.5]
  erase_prob: 0.0
  erase_area: [0.02, 0.1]
  brightness: 0.15
  contrast: 0.15
  saturation: 0.15
