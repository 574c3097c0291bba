# @package _global_
# Seconds: what the tests run.
defaults:
  # Region appearance features pooled from the rgb cache (backbone: cache: no second
  # EfficientNet pass, no video decoded); depth stored at the render size (the training side
  # resizes it to 384x512).
  - override /featurize/rgb: efficientnet_lite0
  - override /featurize/segmentation: sensor
  - override /featurize/depth: sensor
  - override /featurize/region: sensor

profile: tiny
scenes: {train_per_room_type: 1, val_per_room_type: 1, test_per_room_type: 1, size_scale: 0.7}
render: {width: 64, height: 64}
episodes: {per_room_type: 8}
# No keyword classifier: training it takes minutes (tests train a small one of their own).
speech: {room_types: [bathroom], dev_per_target: 1, test_per_target: 1, snrs_db: [10.0], noises: [white], reverb: false,
  keyword_model: ""}
# workers 1: one render process beside the writing one, as in the default profile.
rollouts: {policy: random, random_steps: 40, workers: 1}
perception: {segmentation_steps: 2, depth_steps: 2, detection_steps: 2, batch_size: 4,
  train_frames: 24, eval_frames: 8}
featurize:
  depth: {map_size: [64, 64]}
  est_depth: {map_size: [64, 64]}
  region: {backbone: cache}
  workers: 0
  max_frames: 48
# Seconds per variant; the caches cover only the visited states (zero rows elsewhere);
# savn adapts all but the LSTM (per-episode copies of its 6.4M weights do not fit 2 cores).
train: {variants: [baseline, segmentation_region], episodes: 32, num_envs: 8, eval_every: 16,
  val_per_room_type: 2, hidden_size: 64, threads: 1,
  missing_features: zero, pretrain_updates: 2,
  pretrain_batch: 16, imitation_episodes: 16, normalize_features: true,
  adapt: [processors, target, action, fuse, actor, critic]}
