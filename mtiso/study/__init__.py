"""Experiments of the paper: the sphere study, the closed-form single-voxel cases, charts."""
