"""Skeletons, motion clips, rotations and the BVH and ZEGGS file formats."""
