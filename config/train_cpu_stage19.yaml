# Stage 19 (issue 11): stage 18 (stage 14's recipe at 448 px) continued, since it validated still
# rising after its 7 epochs: 4 more epochs from its last.pt, 3 at 1e-4 then 1 at 1e-5, a fresh seed.
#   labcl_train --config config/train_cpu_stage19.yaml --out runs/stage19 --threads 2 \
#       --init runs/stage18/last.pt   # from config/train_cpu_stage18.yaml on stage 7's last.pt
model:
  backbone: light
  input_size: 448
  output_stride: 16          # 448 / 16 = G 28
  feature_channels: 128
  projector_hidden: 256
  projector_out: 128
  prototype_hidden: 256
backbone_weights: null
epochs: 4
batch_size: 8
lr: 1.0e-4
lr_decay_at: [0.75]      # round(0.75 x 4) = 3: epoch 4 at 1e-5
lr_decay_factor: 0.1
seed: 19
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
  crop_scale: [0.7, 1.0]
  crop_ratio: [0.8, 1.25]
  blur_prob: 0.3
  blur_sigma: [0.1, 1.5]
  erase_prob: 0.25
  erase_area: [0.02, 0.1]
  brightness: 0.3
  contrast: 0.3
  saturation: 0.3
