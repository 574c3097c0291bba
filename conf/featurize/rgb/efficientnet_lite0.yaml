# EfficientNet-Lite0, pretrained offline (seconds per state on 2 cores instead of ResNet-18's).
{source: model, encoder: efficientnet_lite0, weights: pretrained}
