# The fourth stage of the shipped model (labcl_light_mixed.pt): stage 3 (config/train_cpu_stage3.yaml)
# with directions on the PSDet strips' junctions, read from the paint (labcl_ros.data.pseudo_labels:
# pseudo-labels, switchable; `labcl_eval --pseudo-directions` measures their error where labels carry
# a direction). Why: until now the direction loss saw only synthetic cells, and on real images
# the model's directions and scores were what missed slots. 10 epochs, 8 at 1e-4 then 2 at 1e-5,
# from stage 3's last.pt, a fresh seed: what fits one session of a 2-core CPU.
#   labcl_synth --out data_synth --count 3000 --seed 1 --test-fraction 0.05
#   labcl_train --config config/train_cpu_stage4.yaml --out runs/stage4 --threads 2 \
#       --init checkpoints/labcl_light_mixed/last.pt   # stage 3's last.pt
model:
  backbone: light
  input_size: 256
  output_stride: 16          # 256 / 16 = G 16, as in the paper
  feature_channels: 128
  projector_hidden: 256
  projector_out: 128
  prototype_hidden: 256
backbone_weights: null
epochs: 10
batch_size: 8
lr: 1.0e-4
lr_decay_at: [0.8]
lr_decay_factor: 0.1
seed: 3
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
