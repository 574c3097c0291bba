# SAVN's release's own ResNet-18 feature maps (imported, not computed).
{source: model, encoder: savn_resnet18, weights: savn_release}
