"""Missing and extra material: which extrusions to keep, chosen on occupancy samples of the input.

Every candidate is an extrusion along one of the decompositions' axes over a range of consecutive
slabs (or over a network cylinder's snapped extent): the region present at every height of the range
(it never over-fills), the region present at some height (an envelope, which may over-fill where a
feature crosses the range), or the region empty at every height (a cut, which never removes
material); or a drafted region of a slab, material or hole, tapered as its sections are.
Candidates are taken greedily by how many samples they correct, less a price per loop, until none
pays for itself; then each is dropped again if the rest do as well without it.

The model is (union of the added extrusions) minus (union of the cut ones): a cut removes only empty
space, so it never conflicts with an added extrusion that holds only material.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from scipy import sparse
from shapely.geometry import MultiPolygon

from secad.cad.refine import sections
from secad.cad.refine.config import RefineConfig
from secad.cad.refine.occupancy import tapered_inside
from secad.cad.refine.regions import clean_region, overlay
from secad.cad.refine.surface import Surface

ADD, CUT = "add", "cut"


@dataclass
class Samples:
    """Points in the input's bounding box, uniform and near the surface, with their inside labels."""

    points: np.ndarray
    inside: np.ndarray
    # how far each point was placed off the input's surface along its normal (inf for the uniform
    # ones): those nearer than the input's faceting are inside or outside by how it was tessellated
    depth: np.ndarray


def occupancy_samples(surface: Surface, config: RefineConfig) -> Samples:
    rng = np.random.default_rng(config.seed)
    lower, upper = surface.bounds
    uniform = rng.uniform(lower, upper, size=(config.occupancy_uniform, 3))
    near, normals = surface.surface_samples(config.occupancy_surface, rng)
    offsets = rng.uniform(-config.surface_offset, config.surface_offset, size=(len(near), 1))
    points = np.vstack([uniform, near + offsets * normals])
    depth = np.concatenate([np.full(len(uniform), np.inf), np.abs(offsets[:, 0])])
    return Samples(points, surface.inside(points), depth)


@dataclass
class Candidate:
    """An extrusion that the model may take."""

    operation: str  # ADD or CUT
    source: str  # "intersection", "envelope", "complement" or "network"
    decomposition: int  # which axis decomposition it extrudes along
    low: float
    high: float
    first: int = -1  # slab range, when it is one
    last: int = -1
    network_index: int | None = None
    profile: MultiPolygon | None = None  # filled in lazily for slab ranges
    mask: np.ndarray | None = None  # samples inside the extrusion
    cylinder: dict | None = None  # a network cylinder taken as it is (decomposition -1)
    taper: sections.Taper | None = None  # the drafted region a tapered extrusion extrudes


@dataclass
class Choice:
    """A selected extrusion: its candidate with the profile parts that pay for themselves."""

    candidate: Candidate
    profile: MultiPolygon
    mask: np.ndarray
    loops: int


@dataclass
class Selection:
    choices: list[Choice]
    error_before: int
    error_after: int
    log: list[str] = field(default_factory=list)


def loop_count(region: MultiPolygon) -> int:
    return sum(1 + len(polygon.interiors) for polygon in region.geoms)


class Pool:
    """The candidates of the decompositions (and of the network), with their sample masks."""

    def __init__(self, decompositions: list[sections.Decomposition], samples: Samples, config: RefineConfig) -> None:
        self.decompositions = decompositions
        self.samples = samples
        self.config = config
        self.candidates: list[Candidate] = []
        self._planar: list[np.ndarray] = []
        self._heights: list[np.ndarray] = []
        for index, decomposition in enumerate(decompositions):
            lifted = samples.points @ decomposition.axis.frame.T
            self._planar.append(lifted[:, :2])
            self._heights.append(lifted[:, 2])
            self._add_slab_candidates(index, decomposition)
            self._add_taper_candidates(index, decomposition)

    def planar(self, decomposition: int) -> np.ndarray:
        return self._planar[decomposition]

    def heights(self, decomposition: int) -> np.ndarray:
        return self._heights[decomposition]

    def _add_slab_candidates(self, index: int, decomposition: sections.Decomposition) -> None:
        config = self.config
        levels = decomposition.levels
        heights, planar = self._heights[index], self._planar[index]
        count = len(decomposition.slabs)
        slab_of = np.searchsorted(levels, heights, side="right") - 1
        slab_of[heights == levels[-1]] = count - 1
        slab_of[(heights < levels[0]) | (heights > levels[-1])] = -1
        # ranges are limited so that the candidates of one axis stay within `range_budget`
        reach = max(1, min(config.max_range, config.range_budget // max(count, 1)))
        in_intersection = []
        in_union = []
        for m, slab in enumerate(decomposition.slabs):
            near = np.flatnonzero((slab_of >= m - reach + 1) & (slab_of <= m + reach - 1) & (slab_of >= 0))
            for region, store in ((slab.intersection, in_intersection), (slab.union, in_union)):
                mask = np.zeros(len(heights), dtype=bool)
                if not region.is_empty and len(near):
                    shapely.prepare(region)
                    mask[near] = shapely.contains_xy(region, planar[near, 0], planar[near, 1])
                store.append(mask)
        for first in range(count):
            all_heights = np.zeros(len(heights), dtype=bool)
            every = np.ones(len(heights), dtype=bool)
            some = np.zeros(len(heights), dtype=bool)
            for last in range(first, min(count, first + reach)):
                all_heights |= slab_of == last
                every &= in_intersection[last]
                some |= in_union[last]
                low, high = float(levels[first]), float(levels[last + 1])
                inter = all_heights & every
                if inter.any():
                    self.candidates.append(Candidate(ADD, "intersection", index, low, high, first, last, mask=inter))
                envelope = all_heights & some
                if envelope.any() and (envelope != inter).any():
                    self.candidates.append(Candidate(ADD, "envelope", index, low, high, first, last, mask=envelope))
                empty = all_heights & ~some
                if empty.any():
                    self.candidates.append(Candidate(CUT, "complement", index, low, high, first, last, mask=empty))

    def _add_taper_candidates(self, index: int, decomposition: sections.Decomposition) -> None:
        heights, planar = self._heights[index], self._planar[index]
        for taper in decomposition.tapers:
            # only points within the box of its bottom and top outlines may be inside it
            reach = max(taper.rate * (taper.high - taper.low), 0.0)
            lower, upper = np.asarray(taper.profile.bounds[:2]) - reach, np.asarray(taper.profile.bounds[2:]) + reach
            mask = (heights >= taper.low) & (heights <= taper.high)
            mask &= np.all((planar >= lower) & (planar <= upper), axis=1)
            within = np.flatnonzero(mask)
            rise = heights[within] - taper.low
            inside = tapered_inside(taper.profile, planar[within], taper.rate * rise)
            if taper.hole is not None:
                inside &= ~tapered_inside(taper.hole, planar[within], taper.hole_rate * rise)
            mask[within] = inside
            if mask.any():
                profile = MultiPolygon([taper.profile])
                self.candidates.append(
                    Candidate(
                        taper.operation, "taper", index, taper.low, taper.high, profile=profile, mask=mask, taper=taper
                    )
                )

    def add_network_candidate(
        self, decomposition: int, low: float, high: float, profile: MultiPolygon, network_index: int
    ) -> Candidate:
        heights, planar = self._heights[decomposition], self._planar[decomposition]
        mask = (heights >= low) & (heights <= high)
        inside = np.flatnonzero(mask)
        mask[:] = False
        if not profile.is_empty and len(inside):
            shapely.prepare(profile)
            mask[inside] = shapely.contains_xy(profile, planar[inside, 0], planar[inside, 1])
        candidate = Candidate(
            ADD, "network", decomposition, low, high, network_index=network_index, profile=profile, mask=mask
        )
        self.candidates.append(candidate)
        return candidate

    def profile(self, candidate: Candidate) -> MultiPolygon:
        if candidate.profile is None:
            config = self.config
            decomposition = self.decompositions[candidate.decomposition]
            build = {
                "intersection": sections.range_intersection,
                "envelope": sections.range_union,
                "complement": sections.range_complement,
            }[candidate.source]
            candidate.profile = build(
                decomposition, candidate.first, candidate.last, config.coordinate_grid, config.min_region_area
            )
        return candidate.profile


def _gain_vectors(added: np.ndarray, cut: np.ndarray, inside: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per sample, what covering it changes: for an added extrusion +1 where it fills a missing
    inside sample, -1 where it fills an outside one; for a cut, +1 where it empties a filled outside
    sample, -1 where it empties an inside one."""
    sign = np.where(inside, 1.0, -1.0)
    for_add = np.where(~added & ~cut, sign, 0.0)
    for_cut = np.where(added & ~cut, -sign, 0.0)
    return for_add, for_cut


def _evaluate(pool: Pool, candidate: Candidate, gains: np.ndarray, price: float) -> Choice | None:
    """The candidate restricted to the profile parts that pay for their loops, or None."""
    if candidate.cylinder is not None:
        assert candidate.mask is not None
        loops = len(candidate.cylinder["loops"])
        gain = float(gains[candidate.mask].sum())
        return Choice(candidate, MultiPolygon(), candidate.mask, loops) if gain > price * loops else None
    if candidate.taper is not None:
        # a drafted region is one extrusion: taken whole or not at all
        assert candidate.mask is not None and candidate.profile is not None
        loops = loop_count(candidate.profile) + (candidate.taper.hole is not None)
        gain = float(gains[candidate.mask].sum())
        return Choice(candidate, candidate.profile, candidate.mask, loops) if gain > price * loops else None
    profile = pool.profile(candidate)
    if profile.is_empty:
        return None
    indices = np.flatnonzero(candidate.mask)
    planar = pool.planar(candidate.decomposition)[indices]
    kept, masks, loops = [], [], 0
    for polygon in profile.geoms:
        shapely.prepare(polygon)
        inside = shapely.contains_xy(polygon, planar[:, 0], planar[:, 1])
        gain = float(gains[indices[inside]].sum())
        polygon_loops = 1 + len(polygon.interiors)
        if gain > price * polygon_loops:
            kept.append(polygon)
            masks.append(indices[inside])
            loops += polygon_loops
    if not kept:
        return None
    mask = np.zeros(len(candidate.mask), dtype=bool)
    mask[np.concatenate(masks)] = True
    return Choice(candidate, MultiPolygon(kept), mask, loops)


def _model(choices: list[Choice], size: int) -> tuple[np.ndarray, np.ndarray]:
    added = np.zeros(size, dtype=bool)
    cut = np.zeros(size, dtype=bool)
    for choice in choices:
        if choice.candidate.operation == ADD:
            added |= choice.mask
        else:
            cut |= choice.mask
    return added, cut


def model_error(choices: list[Choice], inside: np.ndarray) -> int:
    added, cut = _model(choices, len(inside))
    return int(np.count_nonzero((added & ~cut) != inside))


def loop_price(inside: np.ndarray, config: RefineConfig) -> float:
    """What a loop must correct to be added: a share of the samples inside the input."""
    return config.min_gain * max(int(np.count_nonzero(inside)), 1)


def select(pool: Pool, config: RefineConfig, start: list[Choice] | None = None) -> Selection:
    """Greedy selection of extrusions from the pool (after the `start` choices, if any)."""
    inside = pool.samples.inside
    size = len(inside)
    price = loop_price(inside, config)
    candidates = [c for c in pool.candidates if c.mask is not None and c.mask.any()]
    if not candidates:
        return Selection(list(start or []), int(inside.sum()), model_error(list(start or []), inside))
    matrix = sparse.csr_matrix(np.vstack([c.mask for c in candidates]).astype(np.float32))
    is_add = np.array([c.operation == ADD for c in candidates])
    choices: list[Choice] = list(start or [])
    log: list[str] = []
    error_before = model_error(choices, inside)
    taken: set[int] = set()
    shortlist = 8
    while len(choices) < config.max_extrusions:
        added, cut = _model(choices, size)
        for_add, for_cut = _gain_vectors(added, cut, inside)
        raw = np.where(is_add, matrix @ for_add, matrix @ for_cut)
        # of two that correct as much, the one that overlaps what is already there less (a boss drawn
        # from the plate's face, not through it: fewer coincident faces for the booleans)
        overlap = np.where(is_add, matrix @ added.astype(np.float32), matrix @ cut.astype(np.float32))
        ranking = raw - config.overlap_penalty * overlap
        ranking[list(taken)] = -np.inf
        best: Choice | None = None
        best_score = 0.0
        best_index = -1
        for index in np.argsort(-ranking)[:shortlist]:
            if raw[index] <= price:
                continue
            gains = for_add if is_add[index] else for_cut
            choice = _evaluate(pool, candidates[index], gains, price)
            if choice is None:
                taken.add(int(index))
                continue
            covered = added if is_add[index] else cut
            overlapping = np.count_nonzero(choice.mask & covered)
            score = float(gains[choice.mask].sum()) - price * choice.loops - config.overlap_penalty * overlapping
            if score > best_score:
                best, best_score, best_index = choice, score, int(index)
        if best is None:
            break
        taken.add(best_index)
        choices.append(best)
        c = best.candidate
        extent = f"[{c.low:.4f}, {c.high:.4f}]"
        log.append(f"{c.operation} {c.source} axis {c.decomposition} {extent} loops {best.loops} gain {best_score:.0f}")
    # drop what the rest make up for
    changed = True
    while changed:
        changed = False
        for position in range(len(choices) - 1, -1, -1):
            rest = choices[:position] + choices[position + 1 :]
            if model_error(rest, inside) - model_error(choices, inside) <= price * choices[position].loops:
                log.append(
                    f"dropped {choices[position].candidate.source} axis {choices[position].candidate.decomposition}"
                )
                choices = rest
                changed = True
                break
    return Selection(choices, error_before, model_error(choices, inside), log)


def merged_profile(parts: list[MultiPolygon], grid: float, min_area: float) -> MultiPolygon:
    return clean_region(overlay("union", parts, None, grid), grid, min_area)
