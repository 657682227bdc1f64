"""The options of the learned field's marching-cubes mesh (FieldMeshConfig), apart from the meshing
so that a command line can be built without importing torch."""

from __future__ import annotations

from dataclasses import dataclass

from secad.errors import ConfigError


@dataclass(frozen=True)
class FieldMeshConfig:
    """The marching-cubes mesh of the learned field."""

    # grid points per side; 0 (the default): no mc.obj, which is asked for (256 shows the field's
    # detail) since the model itself comes from the refinement and mc.obj costs seconds per shape
    resolution: int = 0
    max_deviation: float = 0.05  # largest tolerated gap between the grid-based and the exact field
    exact_resolution: int = 64  # grid of the exact field when the grid-based one deviates

    def __post_init__(self) -> None:
        if self.resolution < 0:
            raise ConfigError("FieldMeshConfig", "resolution", f"{self.resolution} is negative")
