"""Stereo data: the procedural generator, dataset readers and augmentation."""
