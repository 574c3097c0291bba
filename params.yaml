featurize:
  rgb:
    source: model
    encoder: efficientnet_lite0
    weights: pretrained
    precision: openvino_bfloat16
  segmentation:
    source: sensor
  depth:
    source: sensor
    map_size:
    - 64
    - 64
  region:
    source: sensor
    backbone: cache
  modalities:
  - rgb
  - segmentation
  - depth
  - region
  est_segmentation:
    source: model
    encoder: perception_deeplab
    weights: datasets/perception/segmentation.pt
    precision: bfloat16
  est_depth:
    source: model
    encoder: perception_monodepth
    weights: datasets/perception/depth.pt
    map_size:
    - 128
    - 128
    precision: bfloat16
  est_region:
    source: model
    encoder: perception_faster_rcnn
    weights: datasets/perception/detection.pt
    regions: 7
    precision: bfloat16
  splits:
  - train
  - val
  - test
  batch_size: 16
  workers: 0
  device: cpu
  threads: 0
  shard_size: 256
  dtype: float16
  max_frames: 0
scenes:
  seed: 0
  room_types:
  - kitchen
  - living_room
  - bedroom
  - bathroom
  train_per_room_type: 4
  val_per_room_type: 1
  test_per_room_type: 1
  agent_radius: 0.2
  size_scale: 0.6
  max_attempts: 50
render:
  width: 128
  height: 128
  fov_deg: 90.0
  camera_height: 1.5
visibility:
  resolution: 64
  min_pixels: 4
  max_distance: 1.0
episodes:
  seed: 0
  per_room_type: 50
  split: test
speech:
  seed: 0
  room_types:
  - kitchen
  - living_room
  - bedroom
  - bathroom
  dev_voices:
  - en-us
  - en-gb+f3
  - en-gb-scotland+m3
  - en-029+f2
  test_voices:
  - en-gb-x-rp
  - en-us-nyc+f4
  - en-gb-x-gbclan+m2
  - en+f1
  speeds:
  - 130
  - 160
  - 190
  pitches:
  - 35
  - 50
  - 65
  snrs_db:
  - 20.0
  - 10.0
  noises:
  - white
  - pink
  - babble
  reverb: true
  max_audio_seconds: 30.0
  dev_per_target: 3
  test_per_target: 6
  backends:
  - whisper
  - pocketsphinx
  backend: whisper
  whisper_model: ''
  whisper_beam_size: 1
  whisper_prompt: true
  pocketsphinx_grammar: true
  threads: 1
  rescore: true
  denoise: true
  second_opinion: pocketsphinx
  grammar_phrasings: dev
  min_confidence: 0.72
  keyword_model: datasets/speech_keywords/model.pt
  keyword_threshold: 0.8
  keyword_clips: 8000
  keyword_epochs: 12
  keyword_hidden: 192
  keyword_seed: 0
  eval_splits:
  - test
  max_eval_per_split: 144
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
  splits:
  - train
  - val
  - test
  scenes: []
  appearances: 1
perception:
  tasks:
  - segmentation
  - depth
  - detection
  segmentation_steps: 400
  depth_steps: 350
  detection_steps: 240
  batch_size: 16
  lr: 0.001
  train_frames: 6000
  eval_frames: 400
  precision: bfloat16
  device: cpu
train:
  learner: a3c
  variants:
  - baseline
  - segmentation
  - region_feature
  - region_attention
  - segmentation_region
  seed: 0
  seeds:
  - 0
  device: cpu
  episodes: 14000
  num_envs: 32
  max_steps: 30
  lr: 0.0005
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
  adapt:
  - processors
  - target
  - action
  - fuse
  - actor
  - critic
  threads: 2
  hidden_size: 128
  dropout: 0.25
  eval_every: 1000
  val_per_room_type: 25
  features: datasets/features
  missing_features: error
  pretrain_updates: 1500
  pretrain_batch: 256
  pretrain_precision: bfloat16
  imitation_episodes: 8000
  imitation_lr: 0.002
  normalize_features: true
variants:
  baseline:
    inputs:
    - rgb
    description: Baseline - SAVN
  segmentation:
    inputs:
    - rgb
    - segmentation
    description: Segmentation
  depth:
    inputs:
    - rgb
    - depth_native
    description: Depth
  region_feature:
    inputs:
    - rgb
    - region_feature
    description: Region (Feature)
  region_attention:
    inputs:
    - rgb
    - region_attention
    description: Region (Feature) with Self-Attention
  region_proposal:
    inputs:
    - rgb
    - region_proposal
    description: Region (Proposal)
  segmentation_proposal:
    inputs:
    - rgb
    - segmentation
    - region_proposal
    description: Segmentation + Region (Proposal)
  segmentation_region:
    inputs:
    - rgb
    - segmentation
    - region_feature
    description: Segmentation + Region (Feature)
  est_segmentation:
    inputs:
    - rgb
    - est_segmentation
    description: Segmentation (estimated)
  est_depth:
    inputs:
    - rgb
    - est_depth_native
    description: Depth (estimated)
  est_region_feature:
    inputs:
    - rgb
    - est_region_feature
    description: Region (Feature) (estimated)
  est_region_attention:
    inputs:
    - rgb
    - est_region_attention
    description: Region (Feature) with Self-Attention (estimated)
  est_region_proposal:
    inputs:
    - rgb
    - est_region_proposal
    description: Region (Proposal) (estimated)
  est_segmentation_proposal:
    inputs:
    - rgb
    - est_segmentation
    - est_region_proposal
    description: Segmentation + Region (Proposal) (estimated)
  est_segmentation_region:
    inputs:
    - rgb
    - est_segmentation
    - est_region_feature
    description: Segmentation + Region (Feature) (estimated)
  baseline_savn:
    inputs:
    - rgb
    learner: savn
    description: Baseline - SAVN (learner savn)
  segmentation_savn:
    inputs:
    - rgb
    - segmentation
    learner: savn
    description: Segmentation (learner savn)
  segmentation_only:
    inputs:
    - segmentation
    description: Segmentation without RGB (not in the paper)
  segmentation_rgb_dropout:
    inputs:
    - rgb
    - segmentation
    input_dropout:
      rgb: 0.5
    description: Segmentation with RGB dropout 0.5 (not in the paper)
  baseline_rgb_dropout:
    inputs:
    - rgb
    input_dropout:
      rgb: 0.5
    description: Baseline with RGB dropout 0.5 (not in the paper)
profile: default
