# @package _global_
# SAVN's AI2-THOR release instead of the simulator, at the paper's scale (README: "SAVN's
# AI2-THOR release"): unpack SAVN's data and test_val_split/ at savn_dir first. RGB is the
# release's own ResNet-18 maps; the other modalities need images.hdf5 and their models'
# weights, so only the baseline is trained unless train.variants names more.
defaults:
  - override /featurize/rgb: savn_resnet18

profile: savn
scenes: {source: savn, savn_dir: data/savn}
# The release's 300-d GloVe (thor_glove) when it was imported, else GloVe 50-d.
train: {variants: [baseline], target_embedding: auto}
