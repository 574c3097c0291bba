# @package _global_
# The default profile with the perception stage: the segmentation and region-attention rows on
# estimated modalities beside their exact twins, on the same test episodes (README,
# "Perception: estimated modalities"). About an hour more than `default` on 2 cores; its report
# is in docs/results/estimated/.
defaults:
  - default
  - _self_

profile: estimated
train: {variants: [baseline, segmentation, region_feature, region_attention, est_segmentation,
    est_region_attention]}
