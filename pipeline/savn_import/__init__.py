"""Importer of SAVN's released AI2-THOR offline data into this pipeline's formats.

``python -m pipeline import-savn SRC --out datasets`` reads the release (``thor_offline_data``,
``thor_glove``, ``test_val_split``) and writes what the simulator-based stages would have made:
the scene store, one LeRobot rollout dataset per split (frames from ``images.hdf5``), the rgb
feature cache (``resnet18_featuremap.hdf5`` as encoder ``savn_resnet18``), SAVN's own validation
and test episodes, and the 300-d GloVe table of the targets.
"""
