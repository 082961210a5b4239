"""Synthetic street world ray-cast by a simulated 32-beam lidar, written in the nuScenes layout."""
