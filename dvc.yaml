# Stages run in order by `dvc repro`; the active profile is `profile:` in params.yaml.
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
  speech:
    # Spoken-command corpus (espeak-ng) -> recognition -> target extraction; the figures of
    # issue 5. Needs nothing from the other stages.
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
