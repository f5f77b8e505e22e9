# Stage 20 (issue 11): stage 19's 448 px model with stage 17's near-car scenes as a third source.
# The 448 px input gave the best PSDet and synthetic validation figures (stages 18 and 19) and the
# near-car scenes lifted the real junction at the black car's edge (20160816-1-1365) from 0.836 to
# 0.951 at 384 px (stage 17); the two together are untried. The near-car scenes' testing split
# joins the synthetic validation set, so this run's validation compares with stage 17's, not
# with stages 18 and 19 row for row.
#   labcl_synth --out data_synth_near --count 1000 --seed 3 --near-car 1 --test-fraction 0.05
#   labcl_train --config config/train_cpu_stage20.yaml --out runs/stage20 --threads 2 \
#       --init runs/stage19/last.pt   # stage 18 (448 px on stage 7's last.pt) continued
# From stage 19's last.pt, 6 epochs, 5 at 1e-4 then 1 at 1e-5, a fresh seed.
model:
  backbone: light
  input_size: 448
  output_stride: 16          # 448 / 16 = G 28
  feature_channels: 128
  projector_hidden: 256
  projector_out: 128
  prototype_hidden: 256
backbone_weights: null
epochs: 6
batch_size: 8
lr: 1.0e-4
lr_decay_at: [0.833]     # round(0.833 x 6) = 5: epoch 6 at 1e-5
lr_decay_factor: 0.1
seed: 20
workers: 0
device: cpu
amp: true
cache_images: true
cache_scale: 1.25
steps_per_epoch: 250
ema_decay: 0.998          # validate, keep and ship the weights' moving average
data:
  - {path: data_synth, format: ps2, weight: 0.35, unlabelled_border: 0.0666667}   # 40 px of 600
  - {path: data_synth_near, format: ps2, weight: 0.15, unlabelled_border: 0.0666667}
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
