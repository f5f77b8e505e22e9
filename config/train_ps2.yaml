# The paper's recipe (LaB-CL, Jeong, Roh and Chun 2024) for PS2.0: ResNet-50 at 512 px on a
# 16 x 16 grid, batch 24, 1000 epochs with learning-rate decays at 800 and 900, banks of 256,
# MLPs 2048 / 512, temperature 0.1, weights 1, 1, 10, 1, 100, 1. Every cell is contrasted
# (background_anchors: null), as in the paper; this needs a large GPU.
#   labcl_train --config config/train_ps2.yaml --data PS2.0 --out runs/ps2
#   torchrun --nproc-per-node 4 -m labcl_ros.tools.train --config config/train_ps2.yaml ...
# (batch_size is per process: with N processes use 24 / N to keep the paper's batch.)
model:
  backbone: resnet50
  input_size: 512
  output_stride: 32          # 512 / 32 = G 16
  feature_channels: 512
  projector_hidden: 2048
  projector_out: 512
  prototype_hidden: 2048
backbone_weights: null       # a torchvision ResNet-50 ImageNet state dict file, when available
epochs: 1000
batch_size: 24
lr: 1.0e-3
lr_decay_at: [0.8, 0.9]      # epochs 800 and 900
lr_decay_factor: 0.1
seed: 0
workers: 8
device: auto
amp: false
cache_images: false          # 7,844 images: decode in the workers instead of holding them all
loss:
  temperature: 0.1
  weights: {cl_sh: 1.0, cl_id: 1.0, a_id: 10.0, lc_sh: 1.0, lc_id: 100.0, reg: 1.0}
  contrastive: true
  hard_negatives: true
  further_attraction: true
  hard_negative_fraction: 0.02
  bank_size: 256
  background_anchors: null
  denominator: bcl           # BCL's form (LaB-CL's balanced loss is BCL's); 'printed' keeps the anchor's own term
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
