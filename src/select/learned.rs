//! Keeping the ELPs the learned model scores highest, spread out.
//!
//! Scores are min–max normalised to [0, 1]; when all are equal (a model that cannot tell the ELPs
//! apart, or a single ELP) every score becomes 1 and the spread rule alone decides, which gives
//! the uniform method's evenly spread set. The count comes from the rule: `threshold T` keeps the
//! top (1 − T) fraction (the paper's semantics), `budget N` keeps N, `target_error E` bisects the
//! count for the smallest one whose measured luminance SMAPE is at most E.
//!
//! **Spread.** High scores come in clumps (a shadow edge lights up a whole row of ELPs), and a
//! clump of probes spends the budget on one place while another goes without. So the choice is
//! score-weighted farthest-point sampling: from the hull anchors, repeatedly keep the ELP with
//! the largest `d · (SCORE_FLOOR + s)`, its distance `d` to the nearest kept probe weighted by its
//! score `s`. With equal scores this is the uniform method; a score of 1 lets an ELP win at half
//! the distance a score of 0 needs (scores steer the spread; they do not override it). On top, a hard rule: no ELP closer than
//! `min_distance × L` to a kept probe is kept, where `L` is the spacing a uniform lattice with
//! the same count would have, unless its score is at least `exempt_score` (the model says both
//! matter); ELPs passed over by that rule fill the count, best first, only if nothing else is left.

use super::Spread;
use crate::grid::Grid;
use glam::{IVec3, Vec3};
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// Added to every score in the weight, so a score of 0 still counts distance: a score of 1 wins
/// at half the distance a score of 0 needs. Chosen on validation levels 96–107 (mean placement
/// error against uniform at 10 %: 1.01 at 0.05, 0.98 at 0.2, 0.96 at 0.5, 0.955 at 0.7 and 1, 0.96 at 2).
const SCORE_FLOOR: f32 = 1.0;
/// How far (in final lattice spacings) a new probe updates its neighbours' distances at once.
const UPDATE_REACH: f32 = 1.0;
/// The farthest (in final lattice spacings) a new probe updates at once; beyond, the queue refreshes.
const WIDEST_UPDATE: f32 = 3.0;

/// `scores` mapped linearly onto [0, 1]; all 1 when they are all equal. Non-finite scores (a
/// broken model) are the caller's to reject.
pub fn normalise(scores: &[f32]) -> Vec<f32> {
    let (lo, hi) = scores.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &s| (lo.min(s), hi.max(s)));
    // No spread (or no scores): every candidate scores the same.
    if hi.partial_cmp(&lo) != Some(std::cmp::Ordering::Greater) {
        return vec![1.0; scores.len()];
    }
    scores.iter().map(|&s| ((s - lo) / (hi - lo)).clamp(0.0, 1.0)).collect()
}

/// The probe count the paper's threshold keeps: the top `(1 − threshold)` fraction, rounded up.
pub fn count_for_threshold(threshold: f64, n: usize) -> usize {
    (((1.0 - threshold) * n as f64).ceil().max(0.0) as usize).min(n)
}

/// `count` of the `candidates` (indices into the grid's ELPs, grid order; `scores` normalised, one
/// each), the `anchors` first, as indices into the grid's ELPs in grid order.
pub fn choose(grid: &Grid, candidates: &[usize], scores: &[f32], anchors: &[usize], count: usize, spread: Spread) -> Vec<usize> {
    let count = count.min(candidates.len());
    let position = |k: usize| grid.elps[candidates[k]].position;
    let lattice = (grid.spacing_m * (candidates.len() as f64 / count.max(1) as f64).cbrt()) as f32;
    let exclusion = spread.min_distance as f32 * lattice;
    let bounds = (0..candidates.len()).fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), k| (lo.min(position(k)), hi.max(position(k))));
    let mut kept = Cubes::new(lattice, bounds);
    let mut chosen: Vec<usize> = anchors.iter().filter_map(|a| candidates.binary_search(a).ok()).take(count).collect();
    if chosen.is_empty() && count > 0 {
        // No hull to span (a flat or tiny set): start from the best-scored ELP.
        chosen.extend((0..candidates.len()).min_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b))));
    }
    let mut is_kept = vec![false; candidates.len()];
    for &k in &chosen {
        is_kept[k] = true;
        kept.insert(k, position(k));
    }
    let weight = |k: usize| SCORE_FLOOR + scores[k];
    // `distance[k]` is exact wherever it is at most `reach`: every kept probe updates the
    // candidates within `reach` of it, or within its own distance to the other kept probes if
    // that is larger (what plain farthest-point sampling would need; capped, so a probe in a
    // sparse region does not scan half the level), at once. A larger one is an
    // upper bound, refreshed from the kept probes when it reaches the top of the queue. Keys only
    // fall, so a refreshed top is the true best (as in lazy greedy); an entry whose distance has
    // fallen since it was queued goes back in with its current key.
    let reach = UPDATE_REACH * lattice;
    let mut nearby = Cubes::new(reach, bounds);
    (0..candidates.len()).for_each(|k| nearby.insert(k, position(k)));
    let mut distance: Vec<f32> = (0..candidates.len())
        .map(|k| chosen.iter().map(|&c| position(c).distance(position(k))).fold(f32::INFINITY, f32::min))
        .collect();
    let mut queue: BinaryHeap<Candidate> = (0..candidates.len()).filter(|&k| !is_kept[k]).map(|k| Candidate { key: distance[k] * weight(k), distance: distance[k], k }).collect();
    let mut passed_over = Vec::new();
    while chosen.len() < count {
        let Some(top) = queue.pop() else { break };
        if is_kept[top.k] {
            continue;
        }
        if top.distance != distance[top.k] {
            // Moved closer to a probe since queued: back in with its current key.
            queue.push(Candidate { key: distance[top.k] * weight(top.k), distance: distance[top.k], k: top.k });
            continue;
        }
        if top.distance > reach {
            let refreshed = kept.nearest_within(position(top.k), top.distance);
            if refreshed < top.distance {
                distance[top.k] = refreshed;
                queue.push(Candidate { key: refreshed * weight(top.k), distance: refreshed, k: top.k });
                continue;
            }
        }
        if top.distance < exclusion && scores[top.k] < spread.exempt_score as f32 {
            is_kept[top.k] = true; // out of the running, unless the count needs it at the end
            passed_over.push(top);
            continue;
        }
        let p = position(top.k);
        chosen.push(top.k);
        is_kept[top.k] = true;
        kept.insert(top.k, p);
        for (k, q) in nearby.within(p, top.distance.clamp(reach, WIDEST_UPDATE * lattice)) {
            distance[k] = distance[k].min(q.distance(p));
        }
    }
    // Passed over in key order: the best of them first.
    chosen.extend(passed_over.into_iter().map(|c| c.k).take(count.saturating_sub(chosen.len())));
    let mut chosen: Vec<usize> = chosen.into_iter().map(|k| candidates[k]).collect();
    chosen.sort_unstable();
    chosen
}

/// A candidate in the lazy queue: largest key first, then the lowest index (grid order), so the
/// order never depends on anything but the inputs.
struct Candidate {
    key: f32,
    distance: f32,
    k: usize,
}

impl Ord for Candidate {
    fn cmp(&self, other: &Self) -> Ordering {
        self.key.total_cmp(&other.key).then(other.k.cmp(&self.k))
    }
}

impl PartialOrd for Candidate {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl PartialEq for Candidate {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}

impl Eq for Candidate {}

/// Points with their indices, binned into cubes of a fixed size over a fixed box (the
/// candidates' bounds): the candidates (to update those near a new probe) and the probes kept
/// so far (to find the nearest one). Dense, since candidates fill their lattice's box.
struct Cubes {
    cube: f32,
    origin: Vec3,
    dims: IVec3,
    members: Vec<Vec<(usize, Vec3)>>,
    /// Every point inserted: scanned instead of the cubes when there are fewer of them.
    points: Vec<Vec3>,
}

impl Cubes {
    /// Cubes of edge `cube` over the box `min..=max`.
    fn new(cube: f32, (min, max): (Vec3, Vec3)) -> Self {
        let cube = cube.max(f32::MIN_POSITIVE);
        let dims = ((max - min) / cube).floor().as_ivec3().max(IVec3::ZERO) + IVec3::ONE;
        Cubes { cube, origin: min, dims, members: vec![Vec::new(); (dims.x * dims.y * dims.z) as usize], points: Vec::new() }
    }

    /// The cube holding `p`, unclamped.
    fn cube_of(&self, p: Vec3) -> IVec3 {
        ((p - self.origin) / self.cube).floor().as_ivec3()
    }

    /// Where cube `c` (inside the box) is in `members`.
    fn slot(&self, c: IVec3) -> usize {
        ((c.z * self.dims.y + c.y) * self.dims.x + c.x) as usize
    }

    fn members_of(&self, c: IVec3) -> &[(usize, Vec3)] {
        if c.cmplt(IVec3::ZERO).any() || c.cmpge(self.dims).any() {
            return &[];
        }
        &self.members[self.slot(c)]
    }

    fn insert(&mut self, k: usize, p: Vec3) {
        let slot = self.slot(self.cube_of(p).clamp(IVec3::ZERO, self.dims - IVec3::ONE));
        self.members[slot].push((k, p));
        self.points.push(p);
    }

    /// The points in the cubes that can hold points within `radius` of `p`.
    fn within(&self, p: Vec3, radius: f32) -> impl Iterator<Item = (usize, Vec3)> + '_ {
        let lo = self.cube_of(p - radius).max(IVec3::ZERO);
        let hi = self.cube_of(p + radius).min(self.dims - IVec3::ONE);
        (lo.z..=hi.z)
            .flat_map(move |z| (lo.y..=hi.y).flat_map(move |y| (lo.x..=hi.x).map(move |x| IVec3::new(x, y, z))))
            .flat_map(|c| self.members_of(c))
            .copied()
    }

    /// The distance from `p` to the nearest point, or `bound` if none is closer: searches shells
    /// of cubes outward until the next shell cannot hold anything closer, or every point if
    /// there are fewer of them than cubes in those shells (few points, far apart).
    fn nearest_within(&self, p: Vec3, bound: f32) -> f32 {
        let shells = (bound / self.cube).min(self.dims.max_element() as f32) + 2.0;
        if (2.0 * shells + 1.0).powi(3) > self.points.len() as f32 {
            return self.points.iter().map(|q| q.distance(p)).fold(bound, f32::min);
        }
        let centre = self.cube_of(p);
        // Past this shell every cube is outside the box.
        let last = (centre.max(self.dims - IVec3::ONE - centre)).max_element().max(0);
        let mut best = bound;
        for shell in 0..=last {
            // Every point in shell `r` is at least (r − 1) cubes away from p.
            if (shell - 1).max(0) as f32 * self.cube >= best {
                break;
            }
            for x in -shell..=shell {
                for y in -shell..=shell {
                    // Only the shell's surface: inside a face's rim, just its two z ends.
                    let on_rim = x.abs() == shell || y.abs() == shell;
                    let step = if on_rim { 1 } else { (2 * shell).max(1) as usize };
                    for z in (-shell..=shell).step_by(step) {
                        best = self.members_of(centre + IVec3::new(x, y, z)).iter().map(|(_, q)| q.distance(p)).fold(best, f32::min);
                    }
                }
            }
        }
        best
    }
}

/// The selection `choose(count)` of the smallest count in `lo..=n` whose `error` is at most
/// `target`, by bisection (the error falls with the count, up to noise; bisection returns a count
/// that meets the target whose predecessor in the search did not). If even all `n` miss the
/// target, all `n` are kept: the dense set is the best there is.
pub fn smallest_within(target: f64, lo: usize, n: usize, choose: impl Fn(usize) -> Vec<usize>, error: impl Fn(&[usize]) -> f64) -> Vec<usize> {
    let (mut lo, mut hi) = (lo.min(n), n);
    let mut best = choose(hi);
    if error(&best) > target {
        tracing::warn!("even all {n} valid ELPs miss the target error {target}; keeping them all");
        return best;
    }
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        let kept = choose(mid);
        if error(&kept) <= target {
            hi = mid;
            best = kept;
        } else {
            lo = mid + 1;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    fn line(n: i32) -> Grid {
        Grid::new(1.0, DVec3::ZERO, DVec3::new(n as f64 - 1.0, 0.0, 0.0), |id| id.as_vec3()).unwrap()
    }

    const SPREAD: Spread = Spread { min_distance: 0.5, exempt_score: 0.95 };

    #[test]
    fn normalising_maps_onto_the_unit_interval_and_equal_scores_onto_one() {
        assert_eq!(normalise(&[2.0, 4.0, 3.0]), [0.0, 1.0, 0.5]);
        assert_eq!(normalise(&[0.3; 4]), [1.0; 4]);
        assert_eq!(normalise(&[7.0]), [1.0]);
        assert!(normalise(&[]).is_empty());
    }

    #[test]
    fn the_threshold_keeps_the_top_fraction() {
        assert_eq!(count_for_threshold(0.9, 1000), 100);
        assert_eq!(count_for_threshold(0.9, 1001), 101, "rounded up");
        assert_eq!(count_for_threshold(0.0, 10), 10);
        assert_eq!(count_for_threshold(1.0, 10), 0);
    }

    #[test]
    fn a_top_score_wins_at_half_the_distance() {
        let grid = line(20);
        let candidates: Vec<usize> = (0..20).collect();
        let off = Spread { min_distance: 0.0, exempt_score: 1.0 };
        // No anchors: the best-scored ELP (10) first; then ELP 4 at 6 m with score 0.99 (key
        // 6 × 1.99) against ELP 0 at 10 m with score 0 (key 10 × 1)…
        let mut scores = vec![0.0f32; 20];
        (scores[10], scores[4]) = (1.0, 0.99);
        assert_eq!(choose(&grid, &candidates, &scores, &[], 2, off), [4, 10]);
        // …which a score of 0.5 (key 6 × 1.5) does not beat.
        scores[4] = 0.5;
        assert_eq!(choose(&grid, &candidates, &scores, &[], 2, off), [0, 10]);
    }

    #[test]
    fn the_spread_rule_breaks_clumps_unless_the_scores_say_both_matter() {
        // Three ELPs at x = 0.5, 1.0, 1.3; two probes would sit 1.5^(1/3) ≈ 1.14 m apart.
        let xs = [0.5, 1.0, 1.3];
        let grid = Grid::new(1.0, DVec3::ZERO, DVec3::new(2.0, 0.0, 0.0), |id| Vec3::new(xs[id.x as usize], 0.0, 0.0)).unwrap();
        let candidates = vec![0, 1, 2];
        let scores = [0.0, 1.0, 0.95];
        // After ELP 1, ELP 2 (key 0.3 × 1.95) beats ELP 0 (key 0.5 × 1)…
        let off = Spread { min_distance: 0.0, exempt_score: 1.0 };
        assert_eq!(choose(&grid, &candidates, &scores, &[], 2, off), [1, 2]);
        // …but is closer than 0.4 × 1.14 m to it, so the rule passes it over…
        let strict = Spread { min_distance: 0.4, exempt_score: 0.99 };
        assert_eq!(choose(&grid, &candidates, &scores, &[], 2, strict), [0, 1]);
        // …unless its score is high enough to be exempt.
        let exempt = Spread { min_distance: 0.4, exempt_score: 0.9 };
        assert_eq!(choose(&grid, &candidates, &scores, &[], 2, exempt), [1, 2]);
    }

    #[test]
    fn anchors_come_first_and_passed_over_elps_fill_the_count() {
        let grid = line(6);
        let candidates: Vec<usize> = (0..6).collect();
        let scores = [0.0, 1.0, 0.9, 0.8, 0.7, 0.0];
        assert_eq!(choose(&grid, &candidates, &scores, &[0, 5], 6, SPREAD), candidates, "every ELP when the count asks for all");
        // From the anchors: ELP 2 has key 2 × 0.95, ELP 3 2 × 0.85, ELP 1 1 × 1.05.
        assert_eq!(choose(&grid, &candidates, &scores, &[0, 5], 3, SPREAD), [0, 2, 5]);
        assert!(choose(&grid, &candidates, &scores, &[0, 5], 0, SPREAD).is_empty());
        let everything_too_close = Spread { min_distance: 10.0, exempt_score: 1.0 };
        assert_eq!(choose(&grid, &candidates, &scores, &[0, 5], 4, everything_too_close).len(), 4, "the count is met all the same");
    }

    #[test]
    fn equal_scores_give_the_uniform_methods_set() {
        let grid = Grid::new(1.0, DVec3::ZERO, DVec3::splat(5.0), |id| id.as_vec3()).unwrap();
        let valid = vec![true; grid.elps.len()];
        let light: Vec<crate::transport::ElpLight> = valid.iter().map(|&valid| crate::transport::ElpLight { sh: crate::sh::Sh9Rgb::ZERO, valid, occlusion: 0.0, normal_variance: 0.0 }).collect();
        let candidates: Vec<usize> = (0..grid.elps.len()).collect();
        let anchors = super::super::hull_anchors(&grid, &candidates);
        for count in [8, 9, 20, 50] {
            let uniform = super::super::select(&grid, &light, super::super::Method::Uniform { budget: count }, None, None, &crate::pipeline::Silent).unwrap().kept;
            let off = Spread { min_distance: 0.0, exempt_score: 1.0 };
            assert_eq!(choose(&grid, &candidates, &normalise(&vec![0.3; candidates.len()]), &anchors, count, off), uniform, "count {count}");
        }
    }

    #[test]
    fn the_cubes_find_the_nearest_point_and_the_points_nearby() {
        // Points on a jittered lattice with a gap, queried from everywhere: both search paths
        // (shells of cubes, and all points when they are fewer) must agree with brute force.
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut random = move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        let bounds = (Vec3::ZERO, Vec3::splat(20.0));
        for count in [3, 40, 4000] {
            let mut cubes = Cubes::new(1.5, bounds);
            let points: Vec<Vec3> = (0..count).map(|_| Vec3::new(random(), random(), random()) * 20.0).filter(|p| p.x > 5.0 || p.x < 2.0).collect();
            points.iter().enumerate().for_each(|(k, &p)| cubes.insert(k, p));
            for _ in 0..200 {
                let q = Vec3::new(random(), random(), random()) * 20.0;
                let bound = random() * 40.0;
                let expected = points.iter().map(|p| p.distance(q)).fold(bound, f32::min);
                assert_eq!(cubes.nearest_within(q, bound), expected, "{count} points, from {q}");
                let radius = random() * 4.0;
                let mut near: Vec<usize> = cubes.within(q, radius).filter(|(_, p)| p.distance(q) <= radius).map(|(k, _)| k).collect();
                near.sort_unstable();
                let all: Vec<usize> = (0..points.len()).filter(|&k| points[k].distance(q) <= radius).collect();
                assert_eq!(near, all);
            }
        }
    }

    #[test]
    fn bisection_finds_the_smallest_count_within_the_target() {
        let choose = |count: usize| (0..count).collect::<Vec<_>>();
        let error = |kept: &[usize]| 1.0 / kept.len().max(1) as f64;
        assert_eq!(smallest_within(0.1, 4, 100, choose, error).len(), 10);
        assert_eq!(smallest_within(0.5, 4, 100, choose, error).len(), 4, "the lower bound already meets it");
        assert_eq!(smallest_within(0.001, 4, 100, choose, error).len(), 100, "unreachable: keep everything");
    }
}
