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
