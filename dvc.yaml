# Stages run in order by `dvc repro`; the active profile is `profile:` in params.yaml.
vars:
  # What each featurize@MODALITY reads, per split, besides datasets/rollouts: its rollout split,
  # and for region the rgb caches it pools from (featurize.region.backbone: cache), so that it
  # runs after featurize@rgb and again when they change. DVC cannot make a dep conditional on a
  # param, so region depends on them whatever its backbone. The keys are featurize.modalities.
  - featurize_inputs:
      rgb: {train: datasets/rollouts/train, val: datasets/rollouts/val, test: datasets/rollouts/test}
      segmentation: {train: datasets/rollouts/train, val: datasets/rollouts/val, test: datasets/rollouts/test}
      depth: {train: datasets/rollouts/train, val: datasets/rollouts/val, test: datasets/rollouts/test}
      region: {train: datasets/features/train/rgb, val: datasets/features/val/rgb, test: datasets/features/test/rgb}
stages:
  scenes:
    cmd: python -m pipeline generate --out datasets/scenes
    deps:
      - pipeline/sim
      - pipeline/config.py
      - pipeline/constants.py
    params:
      - profile
      - scenes
      - render
      - visibility
      - profiles.${profile}
    outs:
      - datasets/scenes
  rollouts:
    # Every frame of every exploration episode, one LeRobot dataset per split.
    cmd: python -m pipeline rollouts --scenes datasets/scenes --out datasets/rollouts
    deps:
      - datasets/scenes
      - pipeline/rollouts
      - pipeline/sim
      - pipeline/config.py
      - pipeline/constants.py
    params:
      - profile
      - rollouts
      - render
      - profiles.${profile}
    outs:
      - datasets/rollouts
  featurize:
    # Per-frame tensors of one modality per stage (`dvc repro featurize@rgb`): adding a modality
    # runs only its own stage. Training memory-maps these caches and never runs an encoder.
    foreach: ${featurize_inputs}
    do:
      cmd: python -m pipeline featurize --modality ${key} --rollouts datasets/rollouts
        --out datasets/features
      deps:
        - datasets/rollouts
        - ${item.train}
        - ${item.val}
        - ${item.test}
        - featurize
        - pipeline/rollouts/reader.py
        - pipeline/config.py
        - pipeline/constants.py
      params:
        - profile
        - featurize
        - profiles.${profile}
      outs:
        - datasets/features/train/${key}
        - datasets/features/val/${key}
        - datasets/features/test/${key}
  speech:
    # Spoken-command corpus (espeak-ng) -> recognition -> target extraction: accuracy, refusal
    # and wrong-target rates per noise condition. Needs nothing from the other stages.
    cmd: python -m pipeline speech --corpus datasets/speech --metrics reports/speech/metrics.json
      --plot reports/speech/confusion.png --results reports/speech/results.jsonl
    deps:
      - pipeline/speech
      - pipeline/config.py
      - pipeline/constants.py
    params:
      - profile
      - speech
      - profiles.${profile}
    outs:
      - datasets/speech
      - reports/speech/results.jsonl
    metrics:
      - reports/speech/metrics.json:
          cache: false
    plots:
      - reports/speech/confusion.png:
          cache: false
  train:
    # One stage per Table II row (`dvc repro train@baseline`); a profile trains the rows in its
    # `train.variants` and writes a "not trained" note for the others. DVC cannot take a list
    # of deps from params, so every variant depends on the feature caches' folders.
    foreach: ${variants}
    do:
      cmd: python -m pipeline train --variant ${key} --out datasets/models/${key}
      deps:
        - datasets/scenes
        - datasets/features/train
        - datasets/features/val
        - train
        - pipeline/speech/embedding.py
        - pipeline/config.py
        - pipeline/constants.py
      params:
        - profile
        - train
        - variants.${key}
        - profiles.${profile}
      outs:
        - datasets/models/${key}/checkpoints
      metrics:
        - datasets/models/${key}/metrics.json:
            cache: false
      plots:
        - datasets/models/${key}/curves.json:
            cache: false
            x: episodes
            y: val_success
        - datasets/models/${key}/curves.png:
            cache: false

  commands:
    # Every test episode's target spoken (held-out phrasings and voices) and recognised once;
    # all evaluations share it.
    cmd: python -m pipeline commands --out datasets/commands/commands.jsonl
    deps:
      - datasets/scenes
      - evaluate/voice.py
      - pipeline/speech
    params:
      - profile
      - episodes
      - speech
      - profiles.${profile}
    outs:
      - datasets/commands/commands.jsonl
  reference:
    # The random agent and the shortest-path oracle (SPL 1.0: a check of the metric code).
    foreach: [random, oracle]
    do:
      cmd: python -m pipeline evaluate --agent ${item} --overwrite --out datasets/eval/${item}
        --timing reports/timing/${item}.json
      deps:
        - datasets/scenes
        - evaluate
      params:
        - profile
        - episodes
        - profiles.${profile}
      outs:
        - datasets/eval/${item}
      # Wall-clock figures, apart from the evaluation (which the same inputs reproduce).
      metrics:
        - reports/timing/${item}.json:
            cache: false
  evaluate:
    # Each Table II row on the test split, told the true target and the recognised one.
    foreach: ${variants}
    do:
      cmd: >-
        python -m pipeline evaluate --agent policy --variant ${key} --overwrite
        --voice-from datasets/commands/commands.jsonl --out datasets/eval/${key}
        --timing reports/timing/${key}.json
      deps:
        - datasets/scenes
        - datasets/features/test
        - datasets/models/${key}/checkpoints
        - datasets/commands/commands.jsonl
        - evaluate
        - train
      params:
        - profile
        - episodes
        - profiles.${profile}
      outs:
        - datasets/eval/${key}
      metrics:
        - reports/timing/${key}.json:
            cache: false
  report:
    cmd: python -m pipeline report --evals datasets/eval --out reports/eval --metrics reports/metrics.json
      --timing reports/timing
    deps:
      - datasets/eval/baseline
      - datasets/eval/segmentation
      - datasets/eval/depth
      - datasets/eval/region_feature
      - datasets/eval/region_attention
      - datasets/eval/region_proposal
      - datasets/eval/segmentation_proposal
      - datasets/eval/segmentation_region
      - datasets/eval/random
      - datasets/eval/oracle
      - reports/timing/baseline.json
      - reports/timing/segmentation.json
      - reports/timing/depth.json
      - reports/timing/region_feature.json
      - reports/timing/region_attention.json
      - reports/timing/region_proposal.json
      - reports/timing/segmentation_proposal.json
      - reports/timing/segmentation_region.json
      - reports/timing/random.json
      - reports/timing/oracle.json
      - evaluate/report.py
    params:
      - profile
    outs:
      - reports/eval
    metrics:
      - reports/metrics.json:
          cache: false
