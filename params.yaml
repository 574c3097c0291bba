# Settings of every stage. The sections below hold the paper's scale; a profile overrides
# single keys of them. Choose the profile here (`profile:`), or per run with
#   dvc exp run -S profile=tiny        (or: python -m pipeline ... --profile tiny)
profile: default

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
  # Chosen on held-out development phrasings (`python -m pipeline bench speech`: grammar from
  # dev half A, measured on half B, 336 target clips): every Whisper variant is within 3 points
  # of accuracy (0.69-0.72); the pocketsphinx veto with denoising keeps 0.71 and cuts wrong
  # targets from 0.9 % to 0.3 % (the 1 % cap with a margin), so both stay on.
  denoise: true
  second_opinion: pocketsphinx
  grammar_phrasings: dev
  min_confidence: 0.72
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

# Per-frame tensors of each visual modality, cached once per split (featurize/config.py documents
# every key; featurize/encoders.py lists the encoders). `dvc repro featurize@MODALITY` runs one.
# Weights: `pretrained` (a local file in $TORCH_HOME/hub/checkpoints, else the stage fails),
# `random`, or a file path. A profile replaces a modality's whole mapping.
featurize:
  modalities: [rgb, segmentation, depth, region]
  rgb: {source: model, encoder: resnet18, weights: pretrained, input_size: [224, 224], precision: float32}
  segmentation: {source: model, encoder: deeplabv3_resnet50, weights: pretrained, input_size: [224, 224]}
  depth: {source: model, encoder: monodepth2_resnet18, weights: pretrained, input_size: [192, 256], map_size: [384, 512]}
  region: {source: model, encoder: faster_rcnn_resnet50_fpn, weights: pretrained, input_size: [224, 224], regions: 7}
  splits: [train, val, test]
  batch_size: 16
  workers: 2
  device: cpu
  threads: 0
  shard_size: 256
  dtype: float16
  max_frames: 0

# Training of the MVV-IN agent on cached features (train/config.py documents every key), at
# SAVN's scale and hyper-parameters. `variants` lists the paper's Table II rows; `train.variants`
# says which of them a profile trains (empty: all). `python -m pipeline train --variant V`.
train:
  learner: savn
  variants: []
  seed: 0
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

profiles:
  # Seconds: what the tests run.
  tiny:
    scenes: {train_per_room_type: 1, val_per_room_type: 1, test_per_room_type: 1, size_scale: 0.7}
    render: {width: 64, height: 64}
    episodes: {per_room_type: 8}
    speech: {room_types: [bathroom], dev_per_target: 1, test_per_target: 1, snrs_db: [10.0], noises: [white], reverb: false}
    # workers 1: on 2 cores the encoder threads need the second core (rendering is not the
    # bottleneck; `python -m pipeline bench rollouts`).
    rollouts: {policy: random, random_steps: 40, workers: 1}
    # Region appearance features pooled from the rgb cache (backbone: cache: no second
    # EfficientNet pass, no video decoded); depth stored at the render size (the training side
    # resizes it to 384x512).
    featurize:
      rgb: {source: model, encoder: efficientnet_lite0, weights: pretrained}
      segmentation: {source: sensor}
      depth: {source: sensor, map_size: [64, 64]}
      region: {source: sensor, backbone: cache}
      workers: 1
      max_frames: 48
    # Seconds per variant; the caches cover only the visited states (zero rows elsewhere);
    # savn adapts all but the LSTM (per-episode copies of its 6.4M weights do not fit 2 cores).
    train: {variants: [baseline, segmentation_region], episodes: 32, num_envs: 8, eval_every: 16,
      val_per_room_type: 2, hidden_size: 64, threads: 1,
      missing_features: zero, pretrain_updates: 2,
      pretrain_batch: 16, imitation_episodes: 16, normalize_features: true,
      adapt: [processors, target, action, fuse, actor, critic]}
  # `dvc repro` end to end on a 2-core machine within an hour.
  default:
    # 16 small rooms (about 19,700 states in all).
    scenes: {train_per_room_type: 2, val_per_room_type: 1, test_per_room_type: 1, size_scale: 0.6}
    render: {width: 128, height: 128}
    episodes: {per_room_type: 50}
    speech: {dev_per_target: 3, test_per_target: 6, max_eval_per_split: 144}
    # Coverage: every state of every scene is recorded (25,941 frames, 19,728 distinct states)
    # and featurized (max_frames 0), so training reads no zero rows for unvisited states.
    # That fits the hour on 2 cores because EfficientNet-Lite0 runs once per state (rgb, ~45-55
    # frames/s here when the cores are free: ~7 min), region pools from the rgb cache (~1 min)
    # and each stage decodes only the video stream it needs (segmentation, depth ~2 min each).
    # Rollouts: workers 1 (rendering in the writing process), as 2 render workers were slower
    # (38-40 against 43-45 frames/s in `python -m pipeline bench rollouts`), and so was one
    # separate render process (30.6 against 49.9) on the shared 2-core machine.
    rollouts: {policy: coverage, workers: 1}
    # Pretrained offline RGB (EfficientNet-Lite0) and the simulator's own channels for the rest:
    # depth at the render size (the training side resizes it to 384x512; 32 KB a state instead
    # of 393 KB), regions RoIAligned from the rgb cache (backbone: cache).
    # RGB in bfloat16 (autocast on channels_last; AMX here), measured against float32 side by
    # side (README, Featurize): stored features at cosine 0.994, relative error 10 % on rendered
    # frames; bare forward 1.3-1.85x float32's in alternated runs on a loaded machine (one
    # `bench featurize` run under load: 0.86x). `precision: float32` is the exact path.
    featurize:
      rgb: {source: model, encoder: efficientnet_lite0, weights: pretrained, precision: bfloat16}
      segmentation: {source: sensor}
      depth: {source: sensor, map_size: [128, 128]}
      region: {source: sensor, backbone: cache}
      workers: 1
      max_frames: 0
    # The baseline and the paper's best row, ~10 minutes each on 2 cores. From scratch, SAVN's
    # recipe did not learn at this budget (savn, lr 1e-4, 4,000 episodes: validation success
    # flat at 0.08; a3c, lr 5e-4, 16,000 episodes: 0.08 -> 0.14), so the default profile warm
    # starts from the shortest-path expert (not in the paper; train/README.md): 1,500 steps of
    # behaviour cloning on single states, DAgger for the first 8,000 episodes, then a3c. The
    # caches cover every state, so a missing row is an error.
    train: {variants: [baseline, segmentation_region], learner: a3c, lr: 0.0005, episodes: 14000,
      num_envs: 32, eval_every: 1000, val_per_room_type: 25, hidden_size: 128, threads: 2,
      missing_features: error, pretrain_updates: 1500, pretrain_batch: 256,
      imitation_episodes: 8000, imitation_lr: 0.002, normalize_features: true,
      adapt: [processors, target, action, fuse, actor, critic]}
  # The paper's scale: 4 room types x 30 scenes (20/5/5), 224x224, 250 episodes per room type.
  paper: {}
  # SAVN's AI2-THOR release instead of the simulator, at the paper's scale (README: "SAVN's
  # AI2-THOR release"): unpack SAVN's data and test_val_split/ at savn_dir first. RGB is the
  # release's own ResNet-18 maps; the other modalities need images.hdf5 and their models'
  # weights, so only the baseline is trained unless train.variants names more.
  savn:
    scenes: {source: savn, savn_dir: data/savn}
    featurize:
      rgb: {source: model, encoder: savn_resnet18, weights: savn_release}
    # The release's 300-d GloVe (thor_glove) when it was imported, else GloVe 50-d.
    train: {variants: [baseline], target_embedding: auto}
