# ImageNet ResNet-18 (the paper's RGB encoder).
{source: model, encoder: resnet18, weights: pretrained, input_size: [224, 224], precision: float32}
