//! The world-anchored lattice of candidate probes (evaluation light probes, ELPs).
//!
//! ELP `id` sits at `id × spacing` metres from the *world* origin, whatever the scene's bounds or
//! local frame, so growing a level or moving one object never shifts another ELP: the daemon's
//! cache relies on it. The lattice is clipped to the probe volume; ELPs are listed in one canonical
//! order (z, then y, then x ascending), which every later stage keeps.

use crate::config::Config;
use crate::scene::{Aabb, Scene};
use glam::{DVec3, IVec3, Vec3};

/// More candidates than this is a mistake in `grid.spacing` or `unit_scale`, not a level.
pub const MAX_ELPS: u64 = 20_000_000;

/// The probe volume in world metres: the configured one, or else the scene's bounds (`None` for
/// an empty scene without a configured volume).
pub fn volume_m(scene: &Scene, config: &Config) -> Option<(DVec3, DVec3)> {
    let frame = &scene.frame;
    match &config.volume {
        Some(v) => Some((DVec3::from(v.min) * frame.unit_scale, DVec3::from(v.max) * frame.unit_scale)),
        None if scene.bounds.is_empty() => None,
        None => Some((frame.to_world(scene.bounds.min) * frame.unit_scale, frame.to_world(scene.bounds.max) * frame.unit_scale)),
    }
}

/// The probe volume in the local frame.
pub fn volume_local(scene: &Scene, config: &Config) -> Option<Aabb> {
    volume_m(scene, config).map(|(min, max)| Aabb { min: scene.frame.metres_to_local(min), max: scene.frame.metres_to_local(max) })
}

/// One candidate probe.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Elp {
    /// Lattice coordinates: the ELP's stable identity.
    pub id: IVec3,
    /// Local frame, metres.
    pub position: Vec3,
}

/// The ELPs inside a probe volume.
#[derive(Clone, Debug)]
pub struct Grid {
    pub spacing_m: f64,
    /// Inclusive lattice-coordinate range.
    pub lo: IVec3,
    pub hi: IVec3,
    /// In canonical order; `elps[index(id)]` is the ELP with lattice coordinates `id`.
    pub elps: Vec<Elp>,
}

#[derive(Debug, thiserror::Error)]
pub enum GridError {
    #[error("the scene has no geometry and no `volume` is set, so there is nowhere to put probes; set `[volume]` min and max")]
    NoVolume,
    #[error("the probe volume holds no lattice point at {spacing} m spacing; enlarge `volume` or reduce `grid.spacing`")]
    Empty { spacing: f64 },
    #[error("{count} ELPs at {spacing} m spacing is more than the {MAX_ELPS} lpnnd accepts; increase `grid.spacing` (is `unit_scale` right? the volume is {size_m:?} m)")]
    TooMany { count: u64, spacing: f64, size_m: [f64; 3] },
}

impl Grid {
    /// The lattice for `scene` under `config`: the configured volume, or else the scene's bounds.
    pub fn for_scene(scene: &Scene, config: &Config) -> Result<Grid, GridError> {
        let (min_m, max_m) = volume_m(scene, config).ok_or(GridError::NoVolume)?;
        Grid::new(config.grid.spacing, min_m, max_m, |id| scene.frame.metres_to_local(id.as_dvec3() * config.grid.spacing))
    }

    /// Lattice points of spacing `spacing_m` inside the world-metre box `min_m..=max_m`;
    /// `to_local` places a lattice id in the local frame.
    pub fn new(spacing_m: f64, min_m: DVec3, max_m: DVec3, to_local: impl Fn(IVec3) -> Vec3) -> Result<Grid, GridError> {
        // A bound that is a lattice point up to rounding (0.3 / 0.1 = 2.9999…) counts as inside.
        const SLACK: f64 = 1e-9;
        let lo_f = (min_m / spacing_m - SLACK).ceil();
        let hi_f = (max_m / spacing_m + SLACK).floor();
        let counts = (hi_f - lo_f + 1.0).max(DVec3::ZERO);
        let count = counts.x * counts.y * counts.z;
        if count < 1.0 {
            return Err(GridError::Empty { spacing: spacing_m });
        }
        if count > MAX_ELPS as f64 || !count.is_finite() {
            return Err(GridError::TooMany { count: count.min(u64::MAX as f64) as u64, spacing: spacing_m, size_m: (max_m - min_m).to_array() });
        }
        let (lo, hi) = (lo_f.as_ivec3(), hi_f.as_ivec3());
        let mut elps = Vec::with_capacity(count as usize);
        for z in lo.z..=hi.z {
            for y in lo.y..=hi.y {
                for x in lo.x..=hi.x {
                    let id = IVec3::new(x, y, z);
                    elps.push(Elp { id, position: to_local(id) });
                }
            }
        }
        Ok(Grid { spacing_m, lo, hi, elps })
    }

    pub fn dims(&self) -> IVec3 {
        self.hi - self.lo + IVec3::ONE
    }

    /// Position of `id` in [`Grid::elps`], if it lies in the grid.
    pub fn index(&self, id: IVec3) -> Option<usize> {
        if id.cmplt(self.lo).any() || id.cmpgt(self.hi).any() {
            return None;
        }
        let d = self.dims();
        let r = id - self.lo;
        Some(((r.z * d.y + r.y) * d.x + r.x) as usize)
    }

    /// The local-frame box spanned by the ELPs.
    pub fn bounds(&self) -> Aabb {
        let mut b = Aabb::EMPTY;
        if let (Some(first), Some(last)) = (self.elps.first(), self.elps.last()) {
            b.grow(first.position);
            b.grow(last.position);
        }
        b
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(spacing: f64, min: [f64; 3], max: [f64; 3]) -> Grid {
        Grid::new(spacing, DVec3::from(min), DVec3::from(max), |id| (id.as_dvec3() * spacing).as_vec3()).unwrap()
    }

    #[test]
    fn lattice_points_are_multiples_of_the_spacing_from_the_world_origin() {
        let g = grid(0.5, [-0.7, 0.0, 0.2], [0.7, 0.3, 1.0]);
        assert_eq!((g.lo, g.hi), (IVec3::new(-1, 0, 1), IVec3::new(1, 0, 2)));
        assert_eq!(g.elps.len(), 6);
        assert_eq!(g.elps[0].position, Vec3::new(-0.5, 0.0, 0.5));
    }

    #[test]
    fn growing_the_volume_keeps_every_existing_elp() {
        let small = grid(0.1, [0.0, 0.0, 0.0], [0.3, 0.3, 0.3]);
        let big = grid(0.1, [-1.05, -0.02, 0.0], [0.77, 0.3, 2.0]);
        for elp in &small.elps {
            let other = big.elps[big.index(elp.id).unwrap()];
            assert_eq!(other, *elp, "ELP {} moved", elp.id);
        }
        // 0.3 / 0.1 rounds below 3 in f64; the bound still counts.
        assert_eq!(small.hi, IVec3::splat(3));
    }

    #[test]
    fn index_inverts_the_canonical_order() {
        let g = grid(1.0, [-2.0, -1.0, 0.0], [2.0, 1.0, 3.0]);
        for (i, elp) in g.elps.iter().enumerate() {
            assert_eq!(g.index(elp.id), Some(i));
        }
        assert_eq!(g.index(IVec3::new(3, 0, 0)), None);
    }

    #[test]
    fn empty_and_absurd_volumes_are_errors() {
        let to_local = |id: IVec3| id.as_vec3();
        assert!(matches!(Grid::new(1.0, DVec3::splat(0.2), DVec3::splat(0.8), to_local), Err(GridError::Empty { .. })));
        let err = Grid::new(0.001, DVec3::ZERO, DVec3::splat(100.0), to_local).unwrap_err();
        assert!(err.to_string().contains("increase `grid.spacing`"), "{err}");
    }
}
