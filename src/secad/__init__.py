"""SECAD: reverse-engineer meshes and voxels into editable sketch-extrude CAD (SECAD-Net, CVPR 2023)."""

__version__ = "0.1.0"
