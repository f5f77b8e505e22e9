# Stage 7 (issue 11): stage 6 (config/train_cpu_384.yaml) with the fine-feature path
# (model.fine_features): layer2's stride-8 map, folded space-to-depth onto the 24 x 24 grid, added
# to the local features by a 1x1 convolution that starts at zero, so the run begins as stage 6's
# model. Aimed at what held the 320 px model back on the PSDet strips (a one-off check, see
# train_cpu_384.yaml): junctions found but placed 3 to 6 px off. 192 x 128 weights, 2 % more FLOPs. Seed 7, as the run of train_cpu_384.yaml started from the
# same weights (its epochs 1 and 2: validation mean F1 0.858 and 0.860), so the two compare.
#   labcl_synth --out data_synth --count 3000 --seed 1 --test-fraction 0.05
#   labcl_train --config config/train_cpu_384_fine.yaml --out runs/fine --threads 2 \
#       --init STAGE6_LAST.pt   # git show 4dc88c4:checkpoints/labcl_light_mixed/last.pt > STAGE6_LAST.pt
model:
  backbone: light
  input_size: 384
  output_stride: 16          # 384 / 16 = G 24
  feature_channels: 128
  projector_hidden: 256
  projector_out: 128
  prototype_hidden: 256
  fine_features: true
backbone_weights: null
epochs: 9
batch_size: 8
lr: 1.0e-4
lr_decay_at: [0.889]     # round(0.889 x 9) = 8: epoch 9 at 1e-5
lr_decay_factor: 0.1
seed: 7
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
