"""Data: the `Sample` structure, the synthetic world, nuScenes-format I/O and datasets."""
