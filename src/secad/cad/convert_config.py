"""The CAD conversion's options (ConvertConfig), apart from the conversion so that a command line can
be built without importing OpenCascade."""

from __future__ import annotations

from dataclasses import dataclass

from secad.errors import ConfigError

CURVE_MODES = ("lines-arcs", "bspline")


@dataclass
class ConvertConfig:
    """How learned sketches become CAD: the sampling grid, the curves, what post-processing drops, and
    the trim box."""

    grid: int = 256  # sketch SDF samples per side (the paper: a fine grid)
    # The network is evaluated at every grid_coarse_step-th pixel first and pixel by pixel only where
    # the zero level may pass (contours.sample_sketch); 1 evaluates every pixel. The contours are
    # those of the full grid wherever the field changes no faster than grid_slope_factor times its
    # slope between the coarse samples, at a sixth of the network's work at the part's boundary.
    grid_coarse_step: int = 4
    grid_slope_factor: float = 2.0
    curves: str = "lines-arcs"  # "lines-arcs" or "bspline" (the paper's periodic B-splines)
    normalized: bool = False  # write in normalized coordinates instead of the input's units
    min_area: float = 1e-4  # loops enclosing less (normalized units^2) are specks
    overlap_threshold: float = 0.95  # the paper: drop the smaller of two cylinders overlapping more
    min_height: float = 0.01  # the paper: drop cylinders with h below this
    fit_tolerance: float = 0.004  # lines-arcs: largest distance of the contour from its line or arc
    bspline_smoothing: float = 0.25  # Dierckx smoothing: mean distance from the contour, in pixels
    overlap_resolution: int = 64  # points per side of the grid that estimates overlaps
    mesh_tolerance: float = 1e-3  # STL/GLB chordal tolerance, relative to the shape's size
    freecad: bool = True  # also write the model as a FreeCAD document (model.FCStd where FreeCAD runs)
    # Trim the model to the input's bounding box (when the field knows it), grown on every side by
    # trim_margin of the largest extent. The network never saw a sample outside that box, so an
    # extrusion running on past it is unconstrained, not learned; the part itself cannot reach past
    # its own box. The margin keeps the box's faces off the part's (coincident faces trouble the
    # booleans, and a thin sheet on the box's face would be cut away) and covers the gap between
    # surface samples: a quarter of a 64^3 input voxel.
    trim: bool = True
    trim_margin: float = 1.0 / 256.0

    def __post_init__(self) -> None:
        if self.curves not in CURVE_MODES:
            raise ConfigError("ConvertConfig", "curves", f"one of {', '.join(CURVE_MODES)}, not {self.curves!r}")
        if self.grid < 16:
            raise ConfigError("ConvertConfig", "grid", f"{self.grid} is too coarse (at least 16)")
        if self.grid_coarse_step < 1:
            step = self.grid_coarse_step
            raise ConfigError("ConvertConfig", "grid_coarse_step", f"{step} is not a step of at least 1")
        if not self.grid_slope_factor > 0:
            raise ConfigError("ConvertConfig", "grid_slope_factor", f"{self.grid_slope_factor} is not positive")
        if not self.trim_margin >= 0:
            raise ConfigError("ConvertConfig", "trim_margin", f"{self.trim_margin} is negative")
