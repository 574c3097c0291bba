{source: model, encoder: deeplabv3_resnet50, weights: pretrained, input_size: [224, 224]}
