{source: model, encoder: faster_rcnn_resnet50_fpn, weights: pretrained, input_size: [224, 224], regions: 7}
