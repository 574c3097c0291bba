{source: model, encoder: monodepth2_resnet18, weights: pretrained, input_size: [192, 256], map_size: [384, 512]}
