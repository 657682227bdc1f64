"""The refinement stage's settings: every tolerance and constant once, relative to the part's size.

The part is normalized (its largest bounding-box extent is 1, centred at the origin), so a length
here is a fraction of that extent and an angle is in degrees.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from secad.errors import ConfigError

REFINE_MODES = ("sections", "none")


@dataclass
class ScanTolerances:
    """What the refinement can tell apart on a scan. A scan resolves lengths only down to its resolution
    r (the surface's `resolution`: the larger of its point spacing and the pitch of the grid its surface
    is meshed on) and its normals, estimated from neighbours, only to a few degrees; the lengths here
    are multiples of r (areas of r squared), and each tolerance of `RefineConfig` grows to at least them."""

    # planar directions, caps and walls: normals within this angle (degrees) of each other or of an axis
    normal_degrees: float = 8.0
    # a planar direction within this angle of a world axis is that axis
    world_axis_degrees: float = 1.0
    # sketch lines within this angle of horizontal, vertical, parallel or perpendicular are snapped
    snap_degrees: float = 2.0
    level_tolerance: float = 1.0
    min_slab: float = 1.0
    # the noise reaches about three of its standard deviations past a cap
    end_cap_distance: float = 3.0
    # the edges of a scan's surface are rounded by about r: sections keep this far from the caps
    section_inset: float = 2.0
    # sections of one slab differ by about r along their outlines where the part does not change
    section_change: float = 1.0
    section_simplify: float = 0.5
    section_fit_tolerance: float = 1.0
    min_edge: float = 0.5
    line_tolerance: float = 1.0
    tessellation_sagitta: float = 1.0
    snap_distance: float = 1.0
    share_distance: float = 1.0
    min_region_area: float = 4.0
    # a profile's curves are fitted again to the scan's points within this many resolutions of them,
    # those within `wall_refit_reach` of their ends left out (a scan's corners are rounded over a few)
    wall_refit_band: float = 1.5
    wall_refit_reach: float = 2.0


@dataclass(frozen=True)
class ScanSurfaceConfig:
    """How a scan's surface (secad.cad.refine.scan_surface.ScanSurface) reads planes from its oriented points."""

    # a scan's corners are rounded over up to this many resolutions: section corners are sharpened
    # within that span
    rounded_corner_span: float = 4.0
    # ... where the walls on either side of the rounded run turn by more than this (degrees) in all
    sharp_corner_degrees: float = 45.0
    # planar directions: this many mean-shift searches on a lattice of this many directions on the
    # sphere (about 1.6 degrees apart), each of this many steps
    max_directions: int = 32
    direction_lattice: int = 20_000
    mean_shift_steps: int = 6
    # a direction holding less of the scan's area is not reported (the dominant ones need 0.2 %)
    min_direction_share: float = 1e-3
    # a plane fitted to fewer points does not set a direction
    min_plane_points: int = 30
    # a cap level holds at least this many points
    min_cap_points: int = 12
    # rulings (the axes of cylinders and bands): directions of a lattice of this many on the sphere,
    # each scored on at most this many of the points' normals
    ruling_lattice: int = 2000
    ruling_samples: int = 10_000
    # ... a sector of the band of normals round a ruling is part of a curved face where its area is that
    # of a cylinder of at least this many resolutions' radius (the rounded strip along a sharp edge,
    # a few point spacings wide, is none), and the curved face's sectors run on without a gap through
    # at least this many degrees (a flat face square to the ruling fills a sector or two)
    ruling_min_radius: float = 2.0
    ruling_min_degrees: float = 45.0
    # a group of cap points whose heights spread wider than one level tolerance is two planes that stray
    # points joined, and is split where the two sides spread least, when its heights span at most this
    # many tolerances; a wider group is no plane at all (a slanted or curved face's points) and is dropped
    cap_thickness: float = 8.0
    # the points' normals tilt from their faces by a deviation read on the normals within this cone
    # (degrees) of their densest direction, sought within this narrower cone; an axis's caps are the
    # points whose normals lie within this many such deviations of it (at least the refinement's
    # `face_axis_degrees`, within which its walls are counted)
    tilt_cone_degrees: float = 30.0
    tilt_seed_degrees: float = 8.0
    cap_tilts: float = 3.0

    def __post_init__(self) -> None:
        for name in ("tilt_cone_degrees", "tilt_seed_degrees"):
            if not 0 < getattr(self, name) <= 90:
                raise ConfigError("ScanSurfaceConfig", name, f"must be in (0, 90], not {getattr(self, name)!r}")
        if self.cap_tilts < 0:
            raise ConfigError("ScanSurfaceConfig", "cap_tilts", f"must be >= 0, not {self.cap_tilts!r}")


# the datums a designer measures positions from, per world axis
DATUMS = ("world origin", "lower end", "middle")


@dataclass(frozen=True)
class TypedDimensionsConfig:
    """How the designer's grid is estimated and the program snapped to it. Lengths are in normalized
    units (the part's largest extent is 1) unless they say otherwise."""

    enabled: bool = True
    # the units the input may be in, each as the length of one millimetre in it
    units: tuple[tuple[str, float], ...] = (("mm", 1.0), ("cm", 0.1), ("m", 0.001), ("inch", 1 / 25.4))
    # the grid steps a designer types on, in millimetres and in inches (their coarse multiples first)
    metric_steps: tuple[float, ...] = (10.0, 5.0, 1.0, 0.5, 0.1)
    inch_steps: tuple[float, ...] = (1.0, 0.5, 0.25, 0.125, 1 / 16, 1 / 32, 1 / 64)
    # where one step in input units is a step in several units (0.1: 1 mm in cm, 0.1 mm in mm), the
    # unit guessed is the one in which it is nearest this many millimetres
    typical_step_mm: float = 1.0
    # a value counts as on a grid, for the estimate, within this of a multiple (an exact mesh and the
    # fits keep most typed values to about 1e-7 of the part's size), or within the input's resolution
    # times `resolution_share` on a scan
    estimate_tolerance: float = 2e-6
    resolution_share: float = 1.0
    # a step is a candidate only where a value placed at random lies within the estimate's or the snap's
    # tolerance of one of its multiples with at most this chance (a step much finer than the tolerance
    # explains everything, and would move values that are on no grid)
    max_chance: float = 0.1
    # the grid must explain at least this many values and this share of them beyond what chance
    # explains (a refined program has many values no designer typed: the steps of a staircase that
    # follows a slanted wall, the ends of arcs tangent to slanted lines)...
    min_explained: float = 3.0
    min_share: float = 0.1
    # ... and it is the coarsest candidate that explains at least this share of what the best one does
    coarse_share: float = 0.9
    # the datums positions may be measured from, per world axis, in the order a tie picks them: the
    # world origin, the lower end of the input's extent, its middle (a centre of symmetry)
    datums: tuple[str, ...] = DATUMS
    # fewer distinct values than this tell no grid (a plain cylinder has its diameter, two caps and a centre)
    min_values: int = 4
    # values within this share of RefineConfig.snap_distance of a multiple of the grid are snapped (a
    # fit's error on a typed value is up to about 5e-5 of the part's size; a wider reach moves more
    # values that are on no grid onto one, which no occupancy sample can tell)
    snap_share: float = 0.25
    # an arc keeps its snapped centre and radius where its snapped ends lie on that circle within this
    arc_tolerance: float = 1e-9
    # a relation stays where the snapped curves hold it within this (normalized lengths, degrees for
    # angles) or as well as the unsnapped ones did
    relation_tolerance: float = 1e-9
    # the snapped program may fit the occupancy samples worse than the unsnapped one by this much IoU
    max_fit_loss: float = 2e-4

    def __post_init__(self) -> None:
        for name in ("estimate_tolerance", "snap_share", "typical_step_mm"):
            if not getattr(self, name) > 0:
                raise ConfigError("TypedDimensionsConfig", name, f"must be positive, not {getattr(self, name)!r}")
        unknown = [name for name in self.datums if name not in DATUMS]
        if unknown or not self.datums:
            raise ConfigError("TypedDimensionsConfig", "datums", f"some of {', '.join(DATUMS)}, not {self.datums!r}")


@dataclass(frozen=True)
class EdgeBlendsConfig:
    """Fillets and chamfers made on the model's edges where the input has a blend across them
    (secad.cad.refine.edge_blends)."""

    enabled: bool = True
    # also on an input read as points (a scan, a marching-cubes surface), where a region's kind is not
    # to be trusted and both operations are tried: off, as the staircase or noise of such a surface
    # makes a chamfer fit as a round
    on_points: bool = False
    # the most tries, largest blend first: a family of equal blends as one, then each of its blends
    # (each made one builds the whole model again)
    max_regions: int = 4
    # an edge is blended when this share of the points along it lies within the blend's width of the
    # region (a designer blends whole edges: one the region runs along for only part of it is not)
    edge_share: float = 0.95
    # a region along more edges than this is left as it is: it runs along a polygon's many short
    # edges (a profile left as its exact section), not along the edges a designer blended
    max_edges: int = 16
    # ... counted first on the cylinders that stay once the steps are left out, each alone (before the
    # model without the steps is built: a build of a model drawn with polygons takes seconds); the
    # booleans hide some of them, so twice as many
    max_piece_edges: int = 32
    # the points along an edge, this share of the blend's width apart
    edge_spacing: float = 0.25
    # ... and half of them at least this share of the blend's width from the region's surface: the
    # sharp edge a blend replaces lies off it (a 90-degree round's edge 0.29 of its width, a chamfer's
    # 0.5), while the edges of the steps that approximate it lie on it
    sharp_share: float = 0.15
    # the blended model's surface must lie within this share of the blend's width (plus the input's
    # tessellation sagitta) of the region's points, on average over this many of them, and nearer
    # them than the steps it replaces by at least this factor (an exact blend lies on the surface to
    # within its faceting, the steps up to their own height off it)
    max_deviation: float = 0.03
    probes: int = 400
    deviation_drop: float = 0.5
    # a blend is kept only where it fits the occupancy samples better than the model without it by
    # more than this IoU (of the sizes that do, a designer's number first; else a grid multiple unless
    # the measured size fits better by more than typed.max_fit_loss)
    min_gain: float = 1e-4
    # a drafted extrusion drafted this steeply (degrees) or more is a bevel (a mould's drafts are a
    # few degrees, a chamfer's and a countersink's 30 to 60): a chamfer of the edge it bevels takes
    # its place where, without it, the chamfer fits as well (not better: the draft is exact too)
    bevel_degrees: float = 20.0

    def __post_init__(self) -> None:
        if not 0 <= self.bevel_degrees <= 90:
            raise ConfigError("EdgeBlendsConfig", "bevel_degrees", f"must be in [0, 90], not {self.bevel_degrees!r}")
        if self.max_regions < 0:
            raise ConfigError("EdgeBlendsConfig", "max_regions", f"must be >= 0, not {self.max_regions!r}")
        for name in ("probes", "max_edges", "max_piece_edges"):
            if getattr(self, name) < 1:
                raise ConfigError("EdgeBlendsConfig", name, f"must be at least 1, not {getattr(self, name)!r}")
        if not self.max_deviation > 0:
            raise ConfigError("EdgeBlendsConfig", "max_deviation", f"must be positive, not {self.max_deviation!r}")
        for name in ("edge_share", "edge_spacing", "sharp_share", "deviation_drop"):
            if not 0 < getattr(self, name) <= 1:
                raise ConfigError("EdgeBlendsConfig", name, f"must be in (0, 1], not {getattr(self, name)!r}")


@dataclass
class RefineConfig:
    """Settings of `refine_program`. `mode`: "sections" refines the network's program from the input's
    sections (the default), "none" keeps the paper's conversion as it is."""

    mode: str = "sections"
    # --- directions and levels
    # a planar direction is dominant when its planar faces hold at least this share of the surface area
    # (and the axis of cylindrical faces is a candidate when they do)
    direction_min_area: float = 0.002
    # face normals closer than this (degrees) count as one planar direction
    direction_cluster_degrees: float = 0.5
    # a direction within this angle of a world axis is that axis exactly (float noise of the input)
    world_axis_degrees: float = 0.01
    # most candidate extrusion axes tried, best explained first
    max_axes: int = 5
    # directions along which curved faces run straight (a cylinder's axis, an arc band's) are axes too:
    # at most this many of them, each where its rulings' length times the angle they turn through is
    # at least `ruling_min_turning` (normalized units x radians: a hole through a twentieth of the part
    # turns 2 pi over 0.05, 0.31; the stray edges of an irregular tessellation add up to about 0.1)
    ruling_directions: int = 8
    ruling_min_turning: float = 0.25
    # an axis is tried when it explains (as caps and walls) this share of what the best one explains...
    axis_explained_share: float = 0.9
    # ... or this share of the surface that no better axis explains
    axis_min_new_area: float = 0.01
    # a face counts as perpendicular (a cap) or parallel (a wall) to an axis within this angle
    face_axis_degrees: float = 0.1
    # cap planes closer than this along their axis are one level
    level_tolerance: float = 2e-5
    # slabs thinner than this are merged into their neighbour
    min_slab: float = 1e-4
    # an end of the input's extent with a cap plane this near is that plane
    end_cap_distance: float = 1e-4

    # --- sections
    # sections of a slab start this far inside its bounding cap planes
    section_inset: float = 2e-5
    # a slab whose sections differ by at most this much area per length of outline is prismatic: its
    # middle section stands for it (0: only identical sections; a scan's differ by its noise)
    section_change: float = 0.0
    # most section heights per slab where the section changes within it (mesh vertices inside the slab)
    max_section_heights: int = 12
    # a slab whose section at some height exceeds that at every height by this share is cut into
    # `subdivisions` thinner ones (a staircase that follows a tapered or slanted wall; fewer where the
    # axis would have more than `max_slabs`), each at least `min_subdivision_slabs` times min_slab
    # thick (thinner steps would follow the tessellation)
    subdivide_mismatch: float = 0.05
    subdivisions: int = 10
    min_subdivision_slabs: float = 10.0
    # drafted extrusions (tapered walls, cones): a region of a changing slab whose outline at every
    # sectioned height is one mitred offset of its lowest (to `taper_tolerance` tessellation sagittas
    # as a mean distance along its outline, or `taper_residual` of its distance to the lowest) is
    # offered as one tapered extrusion, drafted by at most `max_taper_degrees` off upright, and
    # continued over up to `taper_continuation` cap planes each way (a cone that a cap plane parts)
    tapers: bool = True
    taper_tolerance: float = 1.0
    taper_residual: float = 0.25
    # ... with no point of its highest section farther off the offset than `taper_tolerance` or this
    # share of how far the offset moved (an outline whose ends stay put lies the whole of it off there)
    taper_point_residual: float = 0.75
    max_taper_degrees: float = 75.0
    taper_continuation: int = 2
    # a drafted run of a slab's sections that starts or ends this share of the slab's height from one
    # of its cap planes is drawn to it
    taper_snap_share: float = 0.25
    # the draft of a tapered extrusion's fitted curves replaces that of its section polygons where
    # they differ by at most this share of it (chords' sagitta; more is a fit that went elsewhere)
    taper_refit_share: float = 0.1
    # the sketch plane's rectangle around the part, grown by this, bounds what a cut removes
    frame_margin: float = 0.01
    # section outlines are simplified within this distance (0: as they are; a scan's are noisy)
    section_simplify: float = 0.0
    # polygon coordinates are snapped to this grid so that sections at several heights combine cleanly
    coordinate_grid: float = 1e-7
    # section pieces (and profile parts) enclosing less area than this are dropped
    min_region_area: float = 2e-6
    # a section's chain of segments that does not close (where the mesh has a hole) is closed when its
    # ends lie this near; farther apart, it bounds nothing
    section_closing_gap: float = 1e-4
    # a section's ring enclosing less than this share of min_region_area is a speck, dropped before the
    # even-odd rule; a larger one may still bound material beside its neighbours
    section_speck_share: float = 1e-3

    # --- the network's cylinders
    # a cylinder's extrusion axis within this angle of a dominant direction is snapped to it
    axis_snap_degrees: float = 8.0
    # a cap moves to the input's cap plane at most this far away
    cap_snap_distance: float = 0.06
    # the network's sketch region is grown by this much before it bounds the section profile
    region_margin: float = 0.03
    # extrusions of consecutive slabs whose profiles differ by at most this share of the larger area
    # (plus min_region_area) are one extrusion
    merge_area_share: float = 1e-3
    # a cut that ends at the part's extent runs this far past it, so that no face of it lies in a face
    # of what it cuts
    cut_overrun: float = 1e-3
    # snapping a profile onto the plane's earlier sketches (share_distance) may change its area by at
    # most this share (plus min_region_area); else it stays as it was
    snap_area_share: float = 0.01

    # --- curves
    # vertices and circles of sketches on one plane direction closer than this are made one, so that
    # extrusions sharing a wall share its curves (near misses leave sliver faces in the booleans)
    share_distance: float = 1e-3
    # section vertices closer than this are one (shorter edges trouble the STEP round trip)
    min_edge: float = 1e-5
    # largest distance of a section vertex from the line it is drawn as (a straight wall's are on it)
    line_tolerance: float = 1e-5
    # largest distance of a section vertex from its fitted line or arc
    section_fit_tolerance: float = 2e-4
    # largest sagitta of a tessellated arc's chords: the input's own, measured on its bent edges
    # (`Surface.tessellation`) times `sagitta_margin`, and at least this (so that a finely tessellated
    # input is not held tighter than the section vertices' own rounding)
    tessellation_sagitta: float = 1.2e-3
    sagitta_margin: float = 1.5
    # the chords of one tessellated arc differ in length by at most this factor
    arc_chord_ratio: float = 3.0
    # a vertex turning more than this (degrees) is a corner, and less a step of a tessellated arc: the
    # input's own largest step, measured on its bent edges, times `turn_margin`, and at least this
    # (an exporter's angular tolerance is at most about 30 degrees by default)
    corner_degrees: float = 35.0
    turn_margin: float = 1.2
    # the measured sagitta and step are this quantile of the input's bent edges (edges whose faces meet
    # at more than `bent_edge_degrees` and less than `corner_degrees`), counted edge by edge: a
    # tessellated arc has many short edges, a shallow corner between planar faces a few long ones
    # whose sagitta would be the faces' width; fewer than `tessellation_min_edges` measure nothing
    tessellation_quantile: float = 0.9
    bent_edge_degrees: float = 0.5
    tessellation_min_edges: int = 20
    # an arc of a larger radius (in part sizes) is drawn as a line: its circle is ill-conditioned
    max_arc_radius: float = 10.0
    # one arc turns through at most this (degrees); a loop turning further is a circle or several arcs
    max_arc_degrees: float = 340.0
    # a fitted loop is judged against the section by a polyline within this share of section_fit_tolerance of
    # its curves (a coarser one counts its own chords against long arcs)
    judge_sampling: float = 0.1
    # snapped neighbouring lines closer to parallel than this (degrees) do not meet at their crossing
    # (it lies far off): their shared vertex moves onto one of them instead
    meet_degrees: float = 5.0
    # lines whose lengths differ by at most this share of snap_distance, and longer than
    # `equal_length_min` times it, get an equal-length relation
    equal_length_share: float = 0.05
    equal_length_min: float = 10.0
    # lines within this angle of horizontal, vertical, parallel or perpendicular are snapped
    snap_degrees: float = 0.5
    # radii, lengths and centres that agree within this are made equal
    snap_distance: float = 2e-4
    # on an input read as points (0 here: an exact mesh's sections lie on its faces, and a scan's
    # `scan` tolerances set them), each line and arc of a profile is fitted again to the input's
    # oriented points that lie within `wall_refit_band` of it, face the way its side of the profile
    # does within `wall_refit_degrees`, and lie beyond `wall_refit_reach` of its ends; each vertex moves
    # to where the refitted curves meet, at most `wall_refit_reach` away. A curve with fewer points
    # than `wall_refit_min_points`, or one refitted farther than the reach from its ends, stays.
    wall_refit_band: float = 0.0
    wall_refit_reach: float = 0.0
    wall_refit_degrees: float = 30.0
    wall_refit_min_points: int = 12
    # Where the points are the scan's as measured (`fitting.OrientedPoints.noise` above 0), the band
    # is at least this many of their noise deviations wide on either side: a band narrower than the
    # noise holds its near half only, which draws the fit towards the curve it starts from.
    wall_refit_noise: float = 3.0
    # A sheet: an addition at most `sheet_bands` refit bands thick, whose two faces lie within the
    # noise of each other and whose edges are too low to hold points that face out of them. Its
    # outlines are smoothed along their length over `sheet_smoothing` bands before they are fitted
    # (where a sheet's points end wanders by the noise), and each of its lines and arcs is refitted to
    # where the sheet's own points end (`fitting.SheetPoints`): the points within `sheet_edge_depth`
    # bands inside the curve give the sheet's density, those beyond it how far the sheet reaches.
    sheet_bands: float = 2.0
    sheet_smoothing: float = 1.0
    sheet_edge_depth: float = 1.5

    # --- selection of extrusions
    occupancy_uniform: int = 24_000  # uniform samples in the part's bounding box
    occupancy_surface: int = 24_000  # samples on both sides of the surface
    # offsets of the near-surface samples, as a fraction of the largest extent (uniform in +-this)
    surface_offset: float = 0.01
    # an extrusion is added only if it corrects at least this share of the samples inside the input, per loop
    min_gain: float = 0.0015
    # per sample that an extrusion covers again, a small price (a tie-break towards less overlap)
    overlap_penalty: float = 0.05
    # at most this many extrusions are selected
    max_extrusions: int = 24
    # a whole decomposition along one axis is tried when the slabs between its cap planes number at most
    # this many; their staircases (`subdivisions`) are cut within the same count
    max_slabs: int = 40
    # ranges of consecutive slabs are candidates up to this many slabs long (single slabs always)
    max_range: int = 12
    # at most this many (slab, range length) pairs per axis: many slabs get shorter ranges
    range_budget: int = 120
    seed: int = 0
    # a model with an extrusion poking out of the input's bounding box is trimmed to the box grown by this
    # and by the tessellation's sagitta (a tessellated part's vertices lie on its surface, its facets
    # up to the sagitta inside it: a coarse cylinder's box falls short of the cylinder by that much)
    overhang_trim_margin: float = 1e-4
    # the built solid must also pass BRepCheck after a STEP write and read
    check_step: bool = True
    # builds that adding extrusions one at a time (the last fallback of the build) may try: a count, not
    # seconds, so that the model does not depend on the machine or its load; each checks a whole model
    # (BRepCheck, a STEP round trip), which takes up to a minute on a part of twenty extrusions
    fallback_builds: int = 12
    # --- blends (report.json's "blends": faces no extrusion has, secad.cad.refine.blends)
    # surface samples examined
    blend_samples: int = 20_000
    # a sample whose normal is farther than this (degrees; a scan's normal tolerance if larger) from being
    # parallel or perpendicular to every extrusion axis lies on a face no extrusion has
    blend_degrees: float = 5.0
    # such samples within this many sample spacings of each other are one region (the spacing is the
    # median distance to the nearest sample, over this many of them)...
    blend_link: float = 4.0
    blend_spacing_samples: int = 2000
    # ... listed when it holds at least this share of the surface (smaller ones are tessellation noise)
    blend_min_share: float = 0.002
    # a region is a cylinder when its points lie within this share of its radius of the fitted one
    blend_fit: float = 0.15
    # the model's distance from a region: sought along the normals of this many of its samples, within
    # this reach on either side, in this many steps
    blend_probes: int = 200
    blend_reach: float = 0.05
    blend_probe_steps: int = 101
    # the tolerances for an input that resolves lengths only down to some resolution (a scan)
    scan: ScanTolerances = field(default_factory=ScanTolerances)
    # how a scan's surface reads its planes (given to ScanSurface where the input is built)
    scan_surface: ScanSurfaceConfig = field(default_factory=ScanSurfaceConfig)
    # the designer's grid and the snapping of the refined program's numbers to it
    typed: TypedDimensionsConfig = field(default_factory=TypedDimensionsConfig)
    # fillets and chamfers where the input's blends run along the model's edges
    edge_blends: EdgeBlendsConfig = field(default_factory=EdgeBlendsConfig)

    def __post_init__(self) -> None:
        if self.mode not in REFINE_MODES:
            raise ConfigError("RefineConfig", "mode", f"one of {', '.join(REFINE_MODES)}, not {self.mode!r}")
        for name in (
            "direction_min_area",
            "level_tolerance",
            "min_slab",
            "end_cap_distance",
            "section_inset",
            "coordinate_grid",
            "section_fit_tolerance",
            "line_tolerance",
            "snap_distance",
            "surface_offset",
        ):
            if not getattr(self, name) > 0:
                raise ConfigError("RefineConfig", name, f"must be positive, not {getattr(self, name)!r}")
        for name in (
            "max_axes",
            "max_section_heights",
            "occupancy_uniform",
            "max_extrusions",
            "max_slabs",
            "fallback_builds",
            "blend_samples",
        ):
            if getattr(self, name) < 1:
                raise ConfigError("RefineConfig", name, f"must be at least 1, not {getattr(self, name)!r}")
        if not self.sheet_edge_depth > 0:
            raise ConfigError("RefineConfig", "sheet_edge_depth", f"must be positive, not {self.sheet_edge_depth!r}")
        for name in (
            "section_change",
            "section_simplify",
            "wall_refit_noise",
            "sheet_bands",
            "sheet_smoothing",
            "taper_residual",
            "taper_point_residual",
        ):
            if getattr(self, name) < 0:
                raise ConfigError("RefineConfig", name, f"must be >= 0, not {getattr(self, name)!r}")
        if not 0 < self.corner_degrees < 180:
            raise ConfigError("RefineConfig", "corner_degrees", f"must be in (0, 180), not {self.corner_degrees!r}")

    def for_tessellation(self, sagitta: float, turn_degrees: float) -> RefineConfig:
        """These settings for an input whose tessellated arcs were measured to have chords of this
        sagitta and to turn by this step (`Surface.tessellation`): the sagitta and corner tolerances at
        least their margins above them."""
        return replace(
            self,
            tessellation_sagitta=max(self.tessellation_sagitta, self.sagitta_margin * sagitta),
            corner_degrees=max(self.corner_degrees, self.turn_margin * turn_degrees),
        )

    def for_resolution(self, resolution: float) -> RefineConfig:
        """These settings for an input that resolves lengths down to `resolution` (0: an exact mesh, the
        settings as they are): every tolerance at least what `scan` asks for it."""
        if resolution <= 0:
            return self
        scan = self.scan
        lengths = (
            "level_tolerance",
            "min_slab",
            "end_cap_distance",
            "section_inset",
            "section_change",
            "section_simplify",
            "section_fit_tolerance",
            "min_edge",
            "line_tolerance",
            "tessellation_sagitta",
            "snap_distance",
            "share_distance",
            "wall_refit_band",
            "wall_refit_reach",
        )
        grown = {name: max(getattr(self, name), getattr(scan, name) * resolution) for name in lengths}
        grown["min_region_area"] = max(self.min_region_area, scan.min_region_area * resolution**2)
        for name in ("direction_cluster_degrees", "face_axis_degrees"):
            grown[name] = max(getattr(self, name), scan.normal_degrees)
        grown["world_axis_degrees"] = max(self.world_axis_degrees, scan.world_axis_degrees)
        grown["snap_degrees"] = max(self.snap_degrees, scan.snap_degrees)
        return replace(self, **grown)
