"""Visible regions from scans and clouds (Katz hidden point removal) and LoS distances."""

from realm_swarm.visibility.flip import flip_jacobian, spherical_flip
from realm_swarm.visibility.hpr import hidden_point_removal
from realm_swarm.visibility.region import VisibleRegion

__all__ = ["VisibleRegion", "flip_jacobian", "hidden_point_removal", "spherical_flip"]
