# @package _global_
# Table II at laptop scale: every row with three seeds, on 250 test episodes per room type (the
# same for every row), and the learners side by side (savn beside a3c on the same budget of
# episodes for the baseline and segmentation rows). The default profile's scenes and recipe
# otherwise; `python -m pipeline estimate --profile table2` prints its cost.
defaults:
  - override /featurize/rgb: efficientnet_lite0
  - override /featurize/segmentation: sensor
  - override /featurize/depth: sensor
  - override /featurize/region: sensor

profile: table2
scenes: {train_per_room_type: 4, val_per_room_type: 1, test_per_room_type: 1, size_scale: 0.6}
render: {width: 128, height: 128}
episodes: {per_room_type: 250}
speech: {dev_per_target: 3, test_per_target: 6, max_eval_per_split: 144}
rollouts: {policy: coverage, workers: 1}
featurize:
  rgb: {precision: openvino_bfloat16}
  # Rendered depth at half the render size, as in `default`.
  depth: {map_size: [64, 64]}
  region: {backbone: cache}
  workers: 0
  max_frames: 0
train: {variants: [baseline, segmentation, depth, region_feature, region_attention,
    region_proposal, segmentation_proposal, segmentation_region, baseline_savn,
    segmentation_savn],
  seeds: [0, 1, 2], learner: a3c, lr: 0.0005, episodes: 14000,
  num_envs: 32, eval_every: 1000, val_per_room_type: 25, hidden_size: 128, threads: 2,
  missing_features: error, pretrain_updates: 1500, pretrain_batch: 256, pretrain_precision: bfloat16,
  imitation_episodes: 8000, imitation_lr: 0.002, normalize_features: true,
  adapt: [processors, target, action, fuse, actor, critic]}
# The depth rows read the map at its stored size (`depth_native`: stride-2 convs to 7x7; not in
# the paper) instead of upsampling it to Table I's 384x512 (48x the pixels of a 64x64 map): an
# upsampled map holds no more depth, and Table I's stack over it costs 19x the FLOPs (80.7 MFLOP a
# state against 4.2).
variants:
  depth: {inputs: [rgb, depth_native]}
  est_depth: {inputs: [rgb, est_depth_native]}
