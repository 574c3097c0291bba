# @package _global_
# `dvc repro` end to end on a 2-core machine within an hour. Why each setting, with what was
# measured: train/README.md, "Settings of the default profile".
defaults:
  # Pretrained offline RGB (EfficientNet-Lite0) and the simulator's own channels for the rest.
  - override /featurize/rgb: efficientnet_lite0
  - override /featurize/segmentation: sensor
  - override /featurize/depth: sensor
  - override /featurize/region: sensor

profile: default
# 24 small rooms: 4 training scenes per room type, one appearance each.
scenes: {train_per_room_type: 4, val_per_room_type: 1, test_per_room_type: 1, size_scale: 0.6}
render: {width: 128, height: 128}
episodes: {per_room_type: 50}
speech: {dev_per_target: 3, test_per_target: 6, max_eval_per_split: 144}
# Every state of every scene recorded and featurized, two render processes beside the writer.
rollouts: {policy: coverage, workers: 2}
# Perception networks (the estimated modalities) within 15 minutes on 2 cores.
perception: {segmentation_steps: 400, depth_steps: 350, detection_steps: 240, batch_size: 16,
  train_frames: 6000, eval_frames: 400}
featurize:
  # RGB through OpenVINO in bf16 (`precision: float32` is the exact path, `bfloat16` torch's
  # autocast, also on GPUs).
  rgb: {precision: openvino_bfloat16}
  # Rendered depth stored at half the render size (the `depth` input resizes it to Table I's
  # 384x512, `depth_native` reads it as it is): a quarter of the bytes, and `depth_native`'s
  # convolutions over it cost a sixth of what they cost at 128x128.
  depth: {map_size: [64, 64]}
  est_depth: {map_size: [128, 128], precision: bfloat16}
  # The perception networks under bfloat16 autocast, as they were trained.
  est_segmentation: {precision: bfloat16}
  est_region: {precision: bfloat16}
  # Regions RoIAligned from the rgb cache.
  region: {backbone: cache}
  # No loader processes: a thread decodes a batch or two ahead of the encoder.
  workers: 0
  max_frames: 0
# Five of the eight Table II rows, one seed each, warm-started from the shortest-path expert
# (not in the paper): behaviour cloning on single states, DAgger, then a3c. The caches cover
# every state, so a missing row is an error.
train: {variants: [baseline, segmentation, region_feature, region_attention,
    segmentation_region], learner: a3c,
  lr: 0.0005, episodes: 14000,
  num_envs: 32, eval_every: 1000, val_per_room_type: 25, hidden_size: 128, threads: 2,
  missing_features: error, pretrain_updates: 1500, pretrain_batch: 256,
  pretrain_precision: bfloat16,
  imitation_episodes: 8000, imitation_lr: 0.002, normalize_features: true,
  adapt: [processors, target, action, fuse, actor, critic]}
# The depth rows read the map at its stored size (`depth_native`: stride-2 convs to 7x7; not in
# the paper) instead of upsampling it to Table I's 384x512 (48x the pixels of a 64x64 map): an
# upsampled map holds no more depth, and Table I's stack over it costs 19x the FLOPs (80.7 MFLOP a
# state against 4.2).
variants:
  depth: {inputs: [rgb, depth_native]}
  est_depth: {inputs: [rgb, est_depth_native]}
