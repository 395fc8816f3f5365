# The paper's recipe on nuScenes (docs/training.md): an ImageNet ResNet-50, AdamW at lr 4e-4
# with a cosine schedule, a batch of 8 in total (over all GPUs: torchrun splits it), each
# scene walked as 6 streaming segments, the paper's ODE with 10 bases, 6 intention queries,
# and StreamPETR's R50 decoder (256 dims, 6 layers, 8 heads, FFN 2048, 644 queries, 256
# propagated of a 1024-entry memory) at its 256 x 704 input.
#
#   torchrun --standalone --nproc_per_node 8 --no-python lasp train \
#     --config deploy/train/paper_r50.yaml --data /data/nuscenes --out runs/paper_r50 \
#     --backbone-weights resnet50-imagenet.pth
#
# steps: 24 epochs of the 28130 training samples at 8 a step (StreamPETR trains 24 epochs).
model:
  backbone: resnet50
  image_height: 256
  image_width: 704
  embed_dims: 256
  num_heads: 8
  ffn_dims: 2048
  num_layers: 6
  num_queries: 644
  memory_len: 1024
  memory_topk: 256
  num_propagated: 256
  depth_bins: 64
  depth_max: 61.2
  temporal: ode
  ode_form: paper
  ode_bases: 10
  ode_state_dims: 128
  age_embedding: true
  num_modes: 6
recipe:
  dn_groups: 10
  visible_targets: true
stream: true
segments_per_scene: 6
clip_len: 1
intervals:
  profile: orin
  max_gap: null
batch_size: 8
lr: 0.0004
weight_decay: 0.01
warmup_steps: 500
min_lr_ratio: 0.001
grad_clip: 35.0
steps: 84390
checkpoint_every: 1000
frozen_bn: true          # ImageNet statistics kept (mmdet's norm_eval, as StreamPETR)
per_item_noise: true     # 1 GPU or 8 train the same run
device: auto
precision: bf16
threads: 4
workers: 4
seed: 0
