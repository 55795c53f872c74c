"""reconstruction: calibration, masking, datasets, Gaussian splats, segmentation, the twin."""
