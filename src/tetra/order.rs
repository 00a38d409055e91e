//! Insertion order: a biased randomized insertion order (BRIO, Amenta, Choi
//! and Rote 2003) whose rounds are each sorted along a Hilbert curve.
//!
//! The order only affects speed, never the result (see the module doc of
//! `crate::tetra`). Randomising the rounds keeps cavities small on average;
//! the Hilbert sort inside a round keeps each point close to the previous
//! one, so the location walk is short. A set of at most one round's size
//! (greedy tetrahedralizes a probe's 15–30 neighbours for every score) is
//! inserted from the centre of its box outwards: BRIO's sort cost more than it
//! saved there (greedy 12 % faster in rank order on `cargo bench --bench
//! greedy`'s 10k ELPs), and starting from the middle, so that fewer points fall
//! outside the hull built so far, is 5.7 % fewer instructions than rank order
//! (callgrind, greedy's tetrahedralizations on zdm2 at 3 m). A shuffle is 6 %
//! more.

use glam::DVec3;

/// Rounds shrink by this factor towards the start of the order.
const ROUND_RATIO: usize = 8;
/// Below this size a round is not split further.
const MIN_ROUND: usize = 64;
/// Bits per axis of the Hilbert grid.
const HILBERT_BITS: u32 = 10;

/// A permutation of `0..points.len()` to insert the points in.
pub(crate) fn brio_order(points: &[DVec3]) -> Vec<u32> {
    let mut order: Vec<u32> = (0..points.len() as u32).collect();
    if points.len() <= MIN_ROUND {
        let (lo, hi) = bounds(points);
        let centre = (lo + hi) * 0.5;
        let distance = |i: u32| points[i as usize].distance_squared(centre);
        order.sort_unstable_by(|&i, &j| distance(i).total_cmp(&distance(j)).then(i.cmp(&j)));
        return order;
    }
    shuffle(&mut order);
    let keys = hilbert_keys(points);
    sort_rounds(&mut order, &keys);
    order
}

/// Sort the last `1 − 1/ROUND_RATIO` of `order` by Hilbert key and recurse
/// on the first part, giving rounds of geometrically growing size.
fn sort_rounds(order: &mut [u32], keys: &[u32]) {
    let split = if order.len() < MIN_ROUND {
        0
    } else {
        order.len() / ROUND_RATIO
    };
    let (head, tail) = order.split_at_mut(split);
    // Ties between equal keys fall back to the index, so the sort is total.
    tail.sort_unstable_by_key(|&i| (keys[i as usize], i));
    if !head.is_empty() {
        sort_rounds(head, keys);
    }
}

/// Deterministic Fisher–Yates shuffle (splitmix64 with a fixed seed).
fn shuffle(v: &mut [u32]) {
    let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut next = || {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    for i in (1..v.len()).rev() {
        let j = (next() % (i as u64 + 1)) as usize;
        v.swap(i, j);
    }
}

/// The corners of the box around `points`.
fn bounds(points: &[DVec3]) -> (DVec3, DVec3) {
    points.iter().fold((DVec3::INFINITY, DVec3::NEG_INFINITY), |(lo, hi), &p| (lo.min(p), hi.max(p)))
}

/// Hilbert index of every point on a `2^HILBERT_BITS` grid over the bounding box.
fn hilbert_keys(points: &[DVec3]) -> Vec<u32> {
    let (lo, hi) = bounds(points);
    let cells = (1u32 << HILBERT_BITS) as f64;
    let extent = (hi - lo).max(DVec3::splat(f64::MIN_POSITIVE));
    let scale = cells / extent;
    points
        .iter()
        .map(|&p| {
            let q = ((p - lo) * scale).min(DVec3::splat(cells - 1.0));
            hilbert_index([q.x as u32, q.y as u32, q.z as u32])
        })
        .collect()
}

/// Skilling's transform ("Programming the Hilbert curve", 2004) from axes
/// to the transposed Hilbert index, then bit interleaving.
fn hilbert_index(mut x: [u32; 3]) -> u32 {
    let top = 1u32 << (HILBERT_BITS - 1);
    let mut q = top;
    while q > 1 {
        let p = q - 1;
        for i in 0..3 {
            if x[i] & q != 0 {
                x[0] ^= p;
            } else {
                let t = (x[0] ^ x[i]) & p;
                x[0] ^= t;
                x[i] ^= t;
            }
        }
        q >>= 1;
    }
    x[1] ^= x[0];
    x[2] ^= x[1];
    let mut t = 0;
    let mut q = top;
    while q > 1 {
        if x[2] & q != 0 {
            t ^= q - 1;
        }
        q >>= 1;
    }
    let mut h = 0u32;
    for bit in (0..HILBERT_BITS).rev() {
        for xi in x {
            h = (h << 1) | (((xi ^ t) >> bit) & 1);
        }
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hilbert_curve_fills_blocks_in_unit_steps() {
        // The first 512 indices fill the 8³ corner block, one face-adjacent
        // cell after another.
        let mut cell_of = std::collections::HashMap::new();
        for x in 0..8 {
            for y in 0..8 {
                for z in 0..8 {
                    cell_of.insert(hilbert_index([x, y, z]), [x, y, z]);
                }
            }
        }
        let mut keys: Vec<u32> = cell_of.keys().copied().collect();
        keys.sort_unstable();
        assert_eq!(keys, (0..512).collect::<Vec<_>>());
        for w in keys.windows(2) {
            let (a, b) = (cell_of[&w[0]], cell_of[&w[1]]);
            let dist: u32 = (0..3).map(|i| a[i].abs_diff(b[i])).sum();
            assert_eq!(dist, 1, "{a:?} -> {b:?}");
        }
    }

    #[test]
    fn brio_is_a_permutation() {
        let pts: Vec<DVec3> = (0..1000)
            .map(|i| DVec3::new(i as f64, (i * 7 % 13) as f64, 0.5))
            .collect();
        let mut order = brio_order(&pts);
        order.sort_unstable();
        assert_eq!(order, (0..1000).collect::<Vec<u32>>());
    }
}
