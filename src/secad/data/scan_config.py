"""How a point cloud is cleaned, given normals and tested for inside: `ScanConfig`, every
tolerance of the scan stage once (secad.data.scan runs the stage).
"""

from __future__ import annotations

from dataclasses import dataclass

from secad.errors import SecadError


@dataclass(frozen=True)
class ScanConfig:
    """How a point cloud is cleaned, given normals and tested for inside (defaults chosen on train shapes)."""

    min_points: int = 100
    # A denser scan is thinned at random first: time grows with the points, and on noisy train scans
    # 60k points gave better normals than 100k (k neighbours then span more than the noise)
    max_points: int = 60_000
    outlier_neighbours: int = 8
    outlier_distance: float = 4.0  # times the median k-th-neighbour distance of the cloud
    outlier_local_distance: float = 2.5  # times the median k-th-neighbour distance of the point's neighbours
    # A point stands for at most this many times the median point's area: one still far from its
    # neighbours after outlier removal must not outweigh the surface in the winding number.
    max_relative_area: float = 16.0
    normal_neighbours: int = 24
    area_neighbours: int = 16
    # Principal extents (standard deviations) relative to the largest below which the points lie on
    # a plane (smallest) or a line (middle): a scan of a flat sheet has no inside.
    min_relative_thickness: float = 1e-4
    # Points are moved onto their neighbours' planes when their median distance from those planes is
    # above this share of the point spacing (a noise-free scan is left as it is, its edges sharp).
    noise_to_denoise: float = 0.05
    # The neighbourhood the points are moved onto the plane of (and their normals are read from) is
    # doubled from normal_neighbours, up to max_plane_neighbours, while each doubling moves the points'
    # median distance from their planes up by more than plane_noise_growth times: a neighbourhood
    # narrower than the noise fits the noise, and a wider one finds the points much farther from its
    # plane. On a compact part the distance grows little (the part's own curvature); where the noise is
    # wider than a few point spacings (a slender part: its points lie closer together, its noise is a
    # share of its size) it grows much more, and the wider planes' normals are far more exact. A
    # neighbourhood reaching a thin wall's far face finds the points farther too, but in two layers
    # (sheet_two_layers, below): that is no noise, and the neighbourhood stays. So does one whose points
    # lie off their first planes by less than plane_noise_floor of their spacing: with so little noise
    # the distance grows with a sparse scan's edges and curves, which a wider plane rounds.
    max_plane_neighbours: int = 96
    plane_noise_growth: float = 1.25
    plane_noise_floor: float = 0.15
    winding_expansion_order: int = 1  # order 2 is 3x slower for the same IoU on train shapes
    winding_accuracy: float = 2.0  # libigl's beta: near/far-field split of the Barnes-Hut sum
    # Thin walls: a point is on a wall the inside test cannot see when, a point spacing behind it, the
    # winding number (median over its normal_neighbours) stays below sheet_inside (a wall that the
    # denoising collapsed reads about 0.5 there, the rim of a side never scanned 0.6-0.75) and the
    # measured points around it form two layers (`wall_half_thickness`: 0 for one noisy face, with a
    # standard deviation of about 0.07 over 256 points; 0.13 for faces 1.8 noise deviations apart,
    # 0.23 for 2.4), their moments pooled over sheet_pooling steps along the wall (`pooled_moments`),
    # which narrows that spread. Such walls are rebuilt as two faces where they hold at least
    # sheet_min_share of the points.
    sheet_inside: float = 0.7
    sheet_two_layers: float = 0.06
    sheet_min_share: float = 0.01
    sheet_pooling: int = 128
    # A wall's mid-plane and thickness are read from this many of the uncollapsed points around each
    # wall point: enough that the neighbourhood is far wider than the wall and its noise.
    sheet_neighbours: int = 256
    # Of those, the ones farther from the wall's mid-plane than its half thickness plus sheet_trim noise
    # deviations are stray points, left out of its thickness (`wall_moments`); the bound is read again
    # without them sheet_trim_passes times. The same bound, from the wider planes' median distance,
    # leaves them out of the two layers that keep the plane neighbourhood from growing.
    sheet_trim: float = 4.0
    sheet_trim_passes: int = 2
    # A side never scanned (`close_unseen_side`): the points' area-weighted normals sum to more than
    # this share of their area (a closed scan's sum to about 0).
    unseen_side_share: float = 0.2
    # Rim points (`rim_points`): their neighbours' centroid this share of the neighbours' mean distance
    # away, in a direction whose cosine with the hole's is at least rim_alignment.
    rim_shift: float = 0.3
    rim_alignment: float = 0.9
    # The walls' points within this many point spacings below the rim points give the rim's level.
    rim_window: float = 1.5
    # A level of the rim (`rim_levels`): a peak of the rim points' heights that stands out from the
    # valleys beside it by this share of its count.
    rim_peak_prominence: float = 0.5
    # A level is a plane where its walls do not slant towards the hole: the median cosine of its rim
    # points' normals with the hole's direction at most this (the walls of a stepped part end square to
    # it; a curved underside's rim, such as a lying cylinder's, faces partly into the hole).
    rim_wall_cosine: float = 0.2
    # The planes across the rim close the hole when their area together is the hole's within this share.
    unseen_side_area_tolerance: float = 0.25
    # A mesh none of whose edges is longer than this share of its largest extent samples its surface on a
    # fine, even pitch (marching cubes of a voxel grid, a remeshed scan) instead of following its faces:
    # its facets turn along staircases and ripples, and it is read as max_points points of its surface.
    # A CAD tessellation has long edges on its planar faces and rulings (at least 8.8 % of the part on
    # the val meshes and 5.9 % on every third train mesh: benchmarks/mesh_edges.py); marching cubes of
    # a 1/96 grid, 1.5 %.
    sampled_mesh_edge: float = 0.03
    # The inside test checked against the points' own evidence: from inside samples, rays in the 14
    # directions of a cube's faces and corners are marched through the points' cells (2 point spacings,
    # grown by one cell so that the gaps between points close); a sample from which at least
    # escape_rays of them leave the points' box without meeting a point sees out, and a share of them
    # above filled_share says that the inside test filled space the scanner saw through: a thin-walled
    # channel filled into a bar, 0.35-0.43 of its inside samples; 11 train scans (0.25 % noise, 1 %
    # outliers), 0-0.003, and one at 0.029 whose inside test calls 8 % of its inside samples wrongly
    # (benchmarks/scan_inside_check.py). Only reported: what fills a channel is the plane that closes
    # its open side (close_unseen_side), and a filled pocket no ray sees out of is not caught.
    escape_samples: int = 2000
    escape_rays: int = 3
    filled_share: float = 0.02

    def __post_init__(self) -> None:
        if self.min_points < 4:
            raise SecadError(f"min_points must be at least 4, got {self.min_points}")
        if self.max_points < self.min_points:
            raise SecadError("max_points must be at least min_points")
        if self.max_plane_neighbours < self.normal_neighbours:
            raise SecadError("max_plane_neighbours must be at least normal_neighbours")
        if self.plane_noise_floor < 0.0:
            raise SecadError(f"plane_noise_floor must be at least 0, got {self.plane_noise_floor}")
        if not self.plane_noise_growth > 1.0:
            raise SecadError(f"plane_noise_growth must be above 1, got {self.plane_noise_growth}")
        for name in ("outlier_neighbours", "normal_neighbours", "area_neighbours"):
            if getattr(self, name) < 3:
                raise SecadError(f"{name} must be at least 3, got {getattr(self, name)}")
        if self.sheet_neighbours < 8:
            raise SecadError(f"sheet_neighbours must be at least 8, got {self.sheet_neighbours}")
        if not 0.5 < self.sheet_inside <= 1.0:
            raise SecadError(f"sheet_inside must be in (0.5, 1], got {self.sheet_inside}")
        if not 0.0 < self.sheet_two_layers < 2.0 / 3.0:
            raise SecadError(f"sheet_two_layers must be in (0, 2/3), got {self.sheet_two_layers}")
        if not 0.0 <= self.sheet_min_share <= 1.0:
            raise SecadError(f"sheet_min_share must be in [0, 1], got {self.sheet_min_share}")
        if not self.sheet_trim > 0.0 or self.sheet_trim_passes < 0:
            raise SecadError("sheet_trim must be above 0 and sheet_trim_passes at least 0")
        if self.sheet_pooling < 0:
            raise SecadError(f"sheet_pooling must be at least 0, got {self.sheet_pooling}")
        if not 0.0 < self.unseen_side_share <= 1.0:
            raise SecadError(f"unseen_side_share must be in (0, 1], got {self.unseen_side_share}")
        if not (0.0 < self.rim_shift < 1.0 and -1.0 <= self.rim_alignment <= 1.0 and self.rim_window > 0.0):
            raise SecadError("rim_shift must be in (0, 1), rim_alignment in [-1, 1] and rim_window above 0")
        if not (0.0 < self.rim_peak_prominence <= 1.0 and -1.0 <= self.rim_wall_cosine <= 1.0):
            raise SecadError("rim_peak_prominence must be in (0, 1] and rim_wall_cosine in [-1, 1], got "
                             f"{self.rim_peak_prominence} and {self.rim_wall_cosine}")
        if not 0.0 <= self.sampled_mesh_edge < 1.0:
            raise SecadError(f"sampled_mesh_edge must be in [0, 1), got {self.sampled_mesh_edge}")
        if self.escape_samples < 0 or not 1 <= self.escape_rays <= 14 or not 0.0 <= self.filled_share <= 1.0:
            raise SecadError("escape_samples must be at least 0, escape_rays in [1, 14] and filled_share in [0, 1]")
        if not self.unseen_side_area_tolerance >= 0.0:
            raise SecadError(f"unseen_side_area_tolerance must be at least 0, got {self.unseen_side_area_tolerance}")
        if not (self.outlier_distance > 1.0 and self.outlier_local_distance > 1.0):
            raise SecadError("outlier_distance and outlier_local_distance must be above 1")
