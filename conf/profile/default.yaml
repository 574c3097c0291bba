# @package _global_
# `dvc repro` end to end on a 2-core machine within an hour.
defaults:
  # Pretrained offline RGB (EfficientNet-Lite0) and the simulator's own channels for the rest:
  # depth at the render size (the training side resizes it to 384x512; 32 KB a state instead
  # of 393 KB), regions RoIAligned from the rgb cache (backbone: cache).
  - override /featurize/rgb: efficientnet_lite0
  - override /featurize/segmentation: sensor
  - override /featurize/depth: sensor
  - override /featurize/region: sensor

profile: default
# 24 small rooms (about 31,200 states in all): 4 training scenes per room type. At the same
# featurize budget, 4 scenes gave the baseline the same test success as 2 scenes under 2
# appearance samples each, and a training-to-test gap 14 points smaller
# (docs/results/generalisation.md), so the default spends its frames on scenes.
scenes: {train_per_room_type: 4, val_per_room_type: 1, test_per_room_type: 1, size_scale: 0.6}
render: {width: 128, height: 128}
episodes: {per_room_type: 50}
speech: {dev_per_target: 3, test_per_target: 6, max_eval_per_split: 144}
# Coverage: every state of every scene is recorded (about 41,000 frames, 31,200 states)
# and featurized (max_frames 0), so training reads no zero rows for unvisited states.
# That fits the hour on 2 cores because EfficientNet-Lite0 runs once per state (rgb, ~45-55
# frames/s in float32 when the cores are free; OpenVINO bf16 ~4 min), region pools from the rgb cache (~1 min)
# and each stage decodes only the video stream it needs (segmentation, depth ~2 min each).
# Rollouts: workers 1, one render process beside the writing process (which encodes the RGB
# video in its own thread and writes parquet while the next chunk renders): on 2 cores that
# overlaps rendering with encoding (`python -m pipeline bench rollouts`: end to end 0.6-0.7
# of render alone, against 0.42 with rendering in the writing process).
rollouts: {policy: coverage, workers: 1}
# Perception networks (the estimated modalities) within 15 minutes on 2 cores: 6,000 training
# frames, steps at about 0.55 s (segmentation), 0.6 s (depth) and 0.9 s (detection, its RoIAlign
# as matrix products: perception.models.SeparableRoIAlign) a batch of 16 under bfloat16 autocast;
# scored on 400 frames of each of the validation and test splits.
perception: {segmentation_steps: 400, depth_steps: 350, detection_steps: 240, batch_size: 16,
  train_frames: 6000, eval_frames: 400}
featurize:
  # RGB through OpenVINO in bf16 (AMX here), its pre-processing in the compiled graph,
  # measured against float32 and torch's bfloat16 autocast side by side (README, Featurize:
  # `python -m pipeline bench featurize`). `precision: float32` is the exact path,
  # `precision: bfloat16` torch's autocast (also on GPUs).
  rgb: {precision: openvino_bfloat16}
  depth: {map_size: [128, 128]}
  est_depth: {map_size: [128, 128], precision: bfloat16}
  # The perception networks under bfloat16 autocast (as they were trained): 77 / 39 frames/s
  # for segmentation / detection against 63 / 25 in float32 (bare forward, batch 16, 2 cores).
  est_segmentation: {precision: bfloat16}
  est_region: {precision: bfloat16}
  region: {backbone: cache}
  # No loader processes: a thread decodes a batch or two ahead of the encoder (faster for
  # every modality on 2 cores than one decoding process: `bench featurize`, workers0 vs 1).
  workers: 0
  max_frames: 0
# Four of the eight Table II rows, one seed each: with 4 training scenes per room type a row
# takes 5-7 minutes here, so the hour holds four (the others train with `python -m pipeline
# profile default "train.variants=[...]"`; the depth row's processor, convolutions over the
# 384x512 map, made a behaviour-cloning step take 2.4 s against 0.1 s, about an hour a row).
# Warm-started from the shortest-path expert (not in the paper): behaviour cloning on single
# states (under bfloat16 autocast), DAgger, then a3c. Why this recipe and what was measured:
# train/README.md, "Training recipe of the default profile". The caches cover every state, so
# a missing row is an error.
train: {variants: [baseline, segmentation, region_feature, region_attention], learner: a3c,
  lr: 0.0005, episodes: 14000,
  num_envs: 32, eval_every: 1000, val_per_room_type: 25, hidden_size: 128, threads: 2,
  missing_features: error, pretrain_updates: 1500, pretrain_batch: 256,
  pretrain_precision: bfloat16,
  imitation_episodes: 8000, imitation_lr: 0.002, normalize_features: true,
  adapt: [processors, target, action, fuse, actor, critic]}
