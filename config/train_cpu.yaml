# The model we ship (labcl_light_synth.pt): the paper's losses and schedule on a light backbone
# at 256 px, G 16, sized for two CPU cores: 1,000 training images x 24 epochs = 3,000 steps of
# 8 images (3 views each). Measured with 2 threads: 0.8 s a step on a quiet machine (175 steps
# in 134-144 s), 1.2-2.8 s when shared, plus a few seconds of validation per epoch: about
# 40 minutes quiet, 60-90 minutes on a busy shared machine.
#   labcl_synth --out data/synth --count 1120 --seed 1 --test-fraction 0.1
#   labcl_train --config config/train_cpu.yaml --data data/synth --out runs/cpu --threads 2
model:
  backbone: light
  input_size: 256
  output_stride: 16          # 256 / 16 = G 16, as in the paper
  feature_channels: 128
  projector_hidden: 256
  projector_out: 128
  prototype_hidden: 256
backbone_weights: null
epochs: 24
batch_size: 8
lr: 1.0e-3
lr_decay_at: [0.8, 0.9]
lr_decay_factor: 0.1
seed: 0
workers: 0
device: cpu
amp: false
cache_images: true
cache_scale: 1.25
max_images: 1000
max_val_images: 120
loss:
  temperature: 0.1
  weights: {cl_sh: 1.0, cl_id: 1.0, a_id: 10.0, lc_sh: 1.0, lc_id: 100.0, reg: 1.0}
  contrastive: true
  hard_negatives: true
  further_attraction: true
  hard_negative_fraction: 0.02
  bank_size: 256
  background_anchors: null   # every cell is contrasted (8 x 2 x 256 = 4,096 anchors), as in the paper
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
