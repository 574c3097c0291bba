# The settings of every stage at the paper's scale, and the profile composed over them.
#
# params.yaml is composed from this folder (DVC's Hydra composition): edit conf/, not
# params.yaml, then either
#   dvc exp run -S profile=tiny                 (composes, then runs; -S train.episodes=64 too)
#   python -m pipeline profile tiny             (composes params.yaml only; then dvc repro)
# A profile (conf/profile/NAME.yaml) overrides single keys of these sections; a modality's
# encoder settings are replaced whole by choosing another option of conf/featurize/MODALITY/.
defaults:
  - featurize/rgb: resnet18
  - featurize/segmentation: deeplabv3_resnet50
  - featurize/depth: monodepth2_resnet18
  - featurize/region: faster_rcnn_resnet50_fpn
  - _self_
  - profile: default

scenes:
  seed: 0
  room_types: [kitchen, living_room, bedroom, bathroom]
  train_per_room_type: 20
  val_per_room_type: 5
  test_per_room_type: 5
  agent_radius: 0.2
  size_scale: 1.0
  max_attempts: 50

render:
  width: 224
  height: 224
  fov_deg: 90.0
  camera_height: 1.5

visibility:
  resolution: 64
  min_pixels: 4
  max_distance: 1.0

episodes:
  seed: 0
  per_room_type: 250
  split: test

# Spoken commands -> target (pipeline/speech/config.py documents every key). Paper scale:
# 30 clean commands per (room type, target) per split, each also at 20 and 10 dB SNR.
speech:
  seed: 0
  room_types: [kitchen, living_room, bedroom, bathroom]
  dev_voices: [en-us, en-gb+f3, en-gb-scotland+m3, en-029+f2]
  test_voices: [en-gb-x-rp, en-us-nyc+f4, en-gb-x-gbclan+m2, en+f1]
  speeds: [130, 160, 190]
  pitches: [35, 50, 65]
  snrs_db: [20.0, 10.0]
  noises: [white, pink, babble]
  reverb: true
  max_audio_seconds: 30.0
  dev_per_target: 30
  test_per_target: 30
  backends: [whisper, pocketsphinx]
  backend: whisper
  whisper_model: ""
  whisper_beam_size: 1
  whisper_prompt: true
  pocketsphinx_grammar: true
  threads: 1
  rescore: true
  # Chosen on held-out development phrasings (`python -m pipeline bench speech`; README, Speech).
  denoise: true
  second_opinion: pocketsphinx
  grammar_phrasings: dev
  min_confidence: 0.72
  # The keyword classifier (the speech_keywords stage; pipeline/speech/keywords.py). "" turns it
  # off.
  keyword_model: datasets/speech_keywords/model.pt
  # The highest of the thresholds tied on development half B: a refusal is cheaper than a
  # wrong target.
  keyword_threshold: 0.8
  keyword_clips: 8000
  keyword_epochs: 12
  keyword_hidden: 192
  keyword_seed: 0
  eval_splits: [test]
  max_eval_per_split: 0

# Exploration rollouts recorded as LeRobot datasets (pipeline/rollouts/config.py documents
# every key). `coverage` visits every state of every scene, so later stages never render again.
rollouts:
  policy: coverage
  random_steps: 200
  episodes_per_scene: 1
  seed: 0
  workers: 2
  fps: 10
  max_objects: 64
  rgb_codec: h264
  rgb_crf: 23
  rgb_preset: veryfast
  video_gop: 2
  encoder_threads: 1
  chunk_frames: 128
  splits: [train, val, test]
  scenes: []
  # Appearance samples of each training scene (materials, colours, lighting; pipeline/sim/appearance.py).
  appearances: 1

# Per-frame tensors of each visual modality, cached once per split (featurize/config.py documents
# every key; featurize/modalities/NAME.py registers each one's encoders). `dvc repro
# featurize@MODALITY` runs one.
# Weights: `pretrained` (a local file in $TORCH_HOME/hub/checkpoints, else the stage fails),
# `random`, or a file path. Each modality's mapping starts from one option of its group in
# conf/featurize/MODALITY/ (chosen in the defaults list above; a profile overrides the choice);
# a modality without a group has its mapping here.
featurize:
  modalities: [rgb, segmentation, depth, region]
  # The estimated modalities: the perception stage's checkpoints run on the RGB frames (the
  # paper's DeepLab / MonoDepth / Faster R-CNN inputs, trained here on the simulator's ground
  # truth). Each has its ground-truth twin's cache layout and training inputs.
  est_segmentation: {source: model, encoder: perception_deeplab, weights: datasets/perception/segmentation.pt}
  est_depth: {source: model, encoder: perception_monodepth, weights: datasets/perception/depth.pt, map_size: [384, 512]}
  est_region: {source: model, encoder: perception_faster_rcnn, weights: datasets/perception/detection.pt, regions: 7}
  splits: [train, val, test]
  batch_size: 16
  workers: 2
  device: cpu
  threads: 0
  shard_size: 256
  dtype: float16
  max_frames: 0

# Perception networks trained on the training split's ground truth (perception/config.py
# documents every key): the estimated modalities' checkpoints. Trained to convergence here.
perception:
  tasks: [segmentation, depth, detection]
  segmentation_steps: 20000
  depth_steps: 20000
  detection_steps: 20000
  batch_size: 16
  lr: 0.001
  train_frames: 0
  eval_frames: 0
  precision: bfloat16
  device: cpu

# Training of the MVV-IN agent on cached features (train/config.py documents every key), at
# SAVN's scale and hyper-parameters. `variants` lists the paper's Table II rows (and two rows
# trained by a named learner); `train.variants` says which of them a profile trains (empty:
# all): here the eight Table II rows. `python -m pipeline train --variant V`.
train:
  learner: savn
  variants: [baseline, segmentation, depth, region_feature, region_attention, region_proposal,
    segmentation_proposal, segmentation_region]
  seed: 0
  # Seeds each trained variant is trained with (one train@/evaluate@ stage per variant and seed).
  seeds: [0]
  device: cpu
  episodes: 6000000
  num_envs: 16
  max_steps: 30
  lr: 0.0001
  adam_eps: 0.001
  amsgrad: true
  gamma: 0.99
  gae_tau: 1.0
  entropy_weight: 0.01
  value_weight: 0.5
  grad_clip: 100.0
  inner_lr: 0.0001
  inner_every: 6
  inner_max: 4
  adapt: []
  threads: 0
  hidden_size: 512
  dropout: 0.25
  eval_every: 100000
  val_per_room_type: 250
  features: datasets/features
  missing_features: error

# Table II: every row aggregates RGB and the target embedding (and the previous action).
variants:
  baseline: {inputs: [rgb], description: Baseline - SAVN}
  segmentation: {inputs: [rgb, segmentation], description: Segmentation}
  depth: {inputs: [rgb, depth], description: Depth}
  region_feature: {inputs: [rgb, region_feature], description: Region (Feature)}
  region_attention: {inputs: [rgb, region_attention], description: Region (Feature) with Self-Attention}
  region_proposal: {inputs: [rgb, region_proposal], description: Region (Proposal)}
  segmentation_proposal: {inputs: [rgb, segmentation, region_proposal], description: Segmentation + Region (Proposal)}
  segmentation_region: {inputs: [rgb, segmentation, region_feature], description: Segmentation + Region (Feature)}
  # Table II's rows on the estimated modalities (est_*: the perception stage's networks), to set
  # beside the same rows on the simulator's exact channels.
  est_segmentation: {inputs: [rgb, est_segmentation], description: Segmentation (estimated)}
  est_depth: {inputs: [rgb, est_depth], description: Depth (estimated)}
  est_region_feature: {inputs: [rgb, est_region_feature], description: Region (Feature) (estimated)}
  est_region_attention: {inputs: [rgb, est_region_attention], description: Region (Feature) with Self-Attention (estimated)}
  est_region_proposal: {inputs: [rgb, est_region_proposal], description: Region (Proposal) (estimated)}
  est_segmentation_proposal: {inputs: [rgb, est_segmentation, est_region_proposal], description: Segmentation + Region (Proposal) (estimated)}
  est_segmentation_region: {inputs: [rgb, est_segmentation, est_region_feature], description: Segmentation + Region (Feature) (estimated)}
  # The same rows trained by savn whatever train.learner says: a3c against savn on one budget.
  baseline_savn: {inputs: [rgb], learner: savn, description: Baseline - SAVN (learner savn)}
  segmentation_savn: {inputs: [rgb, segmentation], learner: savn, description: Segmentation (learner savn)}
  # Not in the paper: what the policies tell rooms apart by. Segmentation without RGB, and RGB's
  # A-tensor zeroed in half the training episodes (modality dropout; evaluation sees it always).
  segmentation_only: {inputs: [segmentation], description: Segmentation without RGB (not in the paper)}
  segmentation_rgb_dropout: {inputs: [rgb, segmentation], input_dropout: {rgb: 0.5}, description: Segmentation with RGB dropout 0.5 (not in the paper)}
  baseline_rgb_dropout: {inputs: [rgb], input_dropout: {rgb: 0.5}, description: Baseline with RGB dropout 0.5 (not in the paper)}
