"""Data: the synthetic nuScenes-format lidar world, nuScenes loading, sectors, augmentation."""
