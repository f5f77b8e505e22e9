# Stage 12 (issue 11): stage 10's recipe on a deeper backbone. The shipped model does not fit
# even its own training scenes (labcl_eval --data data_synth --split training --max-images 300:
# junctions P 0.944 R 0.922, as on the test split), so capacity may bound it. `light12` is `light`
# with a second block in layer3 (stride 16, 96 channels: +16 % FLOPs at 384 px); --init from
# stage 7 keeps every weight and adds the block.
# Two tries started it as an exact identity (grown_block_scale 0): its zeroed batch-norm scale
# only random-walked, at the base rate (|gamma| 0.0026 on average after 1,000 steps) and at 10x
# (0.0134 after 500), and validation stayed at stage 10's level (0.875 to 0.880). This run starts
# the scale at 0.1, the block in use from the first step, to show whether training grows the
# block or switches it off; the block learns at 10x the base rate (lr_factors).
# From stage 7's last.pt, 7 epochs, 6 at 1e-4 then 1 at 1e-5, a fresh seed.
#   labcl_train --config config/train_cpu_stage12.yaml --out runs/stage12 --threads 2 \
#       --init checkpoints/labcl_light_mixed/last.pt   # stage 7's last.pt
model:
  backbone: light12          # light with a second layer3 block, grown from stage 7
  input_size: 384
  output_stride: 16          # 384 / 16 = G 24
  feature_channels: 128
  projector_hidden: 256
  projector_out: 128
  prototype_hidden: 256
backbone_weights: null
epochs: 7
batch_size: 8
lr: 1.0e-4
lr_decay_at: [0.857]     # round(0.857 x 7) = 6: epoch 7 at 1e-5
lr_decay_factor: 0.1
lr_factors: {backbone.layer3.1.: 10.0}   # the grown block
grown_block_scale: 0.1
seed: 12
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
