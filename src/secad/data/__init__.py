"""Data stage: mesh input, normalization, voxels, occupancy and surface samples, HDF5 datasets."""
