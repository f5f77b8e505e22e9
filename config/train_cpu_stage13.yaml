# Stage 13 (issue 11): stage 10's recipe at three times the rate. Stages 3 to 12 all trained at
# 1e-4 (then 1e-5) from the weights stage 2 left at 1e-3, and every one validated within 0.871 to
# 0.882; a deeper backbone (stage 12) did not lift it either. The question: is the model held in a
# basin by the small rate? The moving average (ema_decay) smooths the larger steps' noise.
# From stage 7's last.pt, 6 epochs, 5 at 3e-4 then 1 at 3e-5, a fresh seed.
#   labcl_train --config config/train_cpu_stage13.yaml --out runs/stage13 --threads 2 \
#       --init checkpoints/labcl_light_mixed/last.pt   # stage 7's last.pt
model:
  backbone: light
  input_size: 384
  output_stride: 16          # 384 / 16 = G 24
  feature_channels: 128
  projector_hidden: 256
  projector_out: 128
  prototype_hidden: 256
backbone_weights: null
epochs: 6
batch_size: 8
lr: 3.0e-4
lr_decay_at: [0.834]     # round(0.834 x 6) = 5: epoch 6 at 3e-5
lr_decay_factor: 0.1
seed: 13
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
