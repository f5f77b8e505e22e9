# Stage 6 (issue 11, item 7): stage 5 (config/train_cpu_320.yaml) at 384 px instead of 320
# (output stride 16, so G 24): the protocol's 10 px at 600 px is 6.4 px here against 5.3 px at
# 320. At 320 px the PSDet validation misses were still mostly localisation (a one-off check, no
# project command: offsets to the nearest prediction spread 3 to 6 px, no common bias; and
# labcl_eval --psdet --sweep 0.3 still left recall at 0.86). Stage 5's weights start
# it (the network is convolutional; labcl_train --init logs the size change).
# 9 epochs, 8 at 1e-4 then 1 at 1e-5, a fresh seed: what fits one CPU session at this size.
#   labcl_synth --out data_synth --count 3000 --seed 1 --test-fraction 0.05
#   labcl_train --config config/train_cpu_384.yaml --out runs/384 --threads 2 \
#       --init checkpoints/labcl_light_mixed/last.pt   # stage 5's last.pt
model:
  backbone: light
  input_size: 384
  output_stride: 16          # 384 / 16 = G 24
  feature_channels: 128
  projector_hidden: 256
  projector_out: 128
  prototype_hidden: 256
backbone_weights: null
epochs: 9
batch_size: 8
lr: 1.0e-4
lr_decay_at: [0.889]     # round(0.889 x 9) = 8: epoch 9 at 1e-5
lr_decay_factor: 0.1
seed: 6
workers: 0
device: cpu
amp: true
cache_images: true
cache_scale: 1.25
steps_per_epoch: 250
data:
  - {path: data_synth, format: ps2, weight: 0.5}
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
  rotation_deg: 180.0
  crop_scale: [0.7, 1.0]
  crop_ratio: [0.8, 1.25]
  blur_prob: 0.3
  blur_sigma: [0.1, 1.5]
  erase_prob: 0.25
  erase_area: [0.02, 0.1]
  brightness: 0.3
  contrast: 0.3
  saturation: 0.3
