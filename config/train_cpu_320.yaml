# An experiment on the input size (issue 11, item 7): stage 4 (config/train_cpu_stage4.yaml) at
# 320 px instead of 256 (output stride 16, so G 20): the protocol's 10 px at 600 px is 5.3 px here
# against 4.3 px at 256, and most PSDet misses are localisation. The network is convolutional, so
# stage 4's weights start it (labcl_train --init accepts another input size and logs it).
# 8 epochs, 7 at 1e-4 then 1 at 1e-5, a fresh seed: what fits the rest of one CPU session.
#   labcl_synth --out data_synth --count 3000 --seed 1 --test-fraction 0.05
#   labcl_train --config config/train_cpu_320.yaml --out runs/320 --threads 2 \
#       --init checkpoints/labcl_light_mixed/last.pt   # stage 4's last.pt
model:
  backbone: light
  input_size: 320
  output_stride: 16          # 320 / 16 = G 20
  feature_channels: 128
  projector_hidden: 256
  projector_out: 128
  prototype_hidden: 256
backbone_weights: null
epochs: 8
batch_size: 8
lr: 1.0e-4
lr_decay_at: [0.875]
lr_decay_factor: 0.1
seed: 5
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
