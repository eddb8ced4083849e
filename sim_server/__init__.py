"""The simulator process: worlds, lidar, physics, ground truth and the radio model."""
