//! Light from punctual lights, as `KHR_lights_punctual` defines and recommends it: inverse-square
//! falloff, the smooth range window, and the smooth spot-cone falloff.

use crate::scene::{Light, LightKind};
use glam::{DVec3, Vec3};

/// A light closer than this (metres) is treated as this far away, so a light placed exactly on a
/// probe or a surface gives a large but finite irradiance.
pub const MIN_LIGHT_DISTANCE: f32 = 0.01;

/// Light arriving at a point from one punctual light, before visibility.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Incident {
    /// Unit vector from the point toward the light.
    pub to_light: Vec3,
    /// Distance to the light, metres (`INFINITY` for a directional light).
    pub distance: f32,
    /// Irradiance on a surface facing the light, linear RGB (lux × colour): the light's colour
    /// times intensity, times `attenuation`.
    pub irradiance: DVec3,
    /// Falloff, range window and cone: what of the light's colour × intensity arrives, a
    /// function of the light's placement alone (1 for a directional light).
    pub attenuation: f64,
}

/// What one evaluation cost, for the effects plan's work counters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LightTests {
    pub spot_cone_tests: u64,
}

/// The light `light` sends to `point`, or `None` where it sends none (beyond its range, outside
/// its cone). Visibility is the caller's (a shadow ray).
#[inline]
pub fn incident(light: &Light, point: Vec3, tests: &mut LightTests) -> Option<Incident> {
    let color = || light.color.as_dvec3() * light.intensity as f64;
    if light.kind == LightKind::Directional {
        return Some(Incident { to_light: -light.direction, distance: f32::INFINITY, irradiance: color(), attenuation: 1.0 });
    }
    let offset = light.position - point;
    let squared = offset.length_squared();
    if let Some(range) = light.range {
        // Most lights are out of range of most points: decided without the square root where
        // the squares alone are sure (`length` is `sqrt(length_squared)`, so this only skips
        // points the exact test below would refuse).
        if squared > range * range * (1.0 + 1e-3) {
            return None;
        }
    }
    let true_distance = squared.sqrt();
    if let Some(range) = light.range {
        if true_distance >= range {
            return None;
        }
    }
    let color = color();
    let to_light = if true_distance > 0.0 { offset / true_distance } else { -light.direction };
    let distance = true_distance.max(MIN_LIGHT_DISTANCE);
    let mut attenuation = 1.0 / (distance as f64 * distance as f64);
    if let Some(range) = light.range {
        attenuation *= range_window(true_distance, range);
    }
    if let LightKind::Spot { inner_cone, outer_cone } = light.kind {
        tests.spot_cone_tests += 1;
        let cone = spot_falloff(light.direction.dot(-to_light), inner_cone, outer_cone);
        if cone <= 0.0 {
            return None;
        }
        attenuation *= cone;
    }
    Some(Incident { to_light, distance: true_distance, irradiance: color * attenuation, attenuation })
}

/// KHR_lights_punctual's recommended window: `clamp(1 − (d/range)⁴, 0, 1)`, which reaches zero
/// smoothly at the range.
pub fn range_window(distance: f32, range: f32) -> f64 {
    let x = (distance as f64 / range as f64).powi(4);
    (1.0 - x).clamp(0.0, 1.0)
}

/// KHR_lights_punctual's recommended spot falloff: a squared linear ramp in cos θ from the outer
/// cone (0) to the inner cone (1).
pub fn spot_falloff(cos_angle: f32, inner_cone: f32, outer_cone: f32) -> f64 {
    let (cos_inner, cos_outer) = (inner_cone.cos() as f64, outer_cone.cos() as f64);
    let scale = 1.0 / (cos_inner - cos_outer).max(0.001);
    let t = ((cos_angle as f64 - cos_outer) * scale).clamp(0.0, 1.0);
    t * t
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::LightSource;

    fn point(range: Option<f32>) -> Light {
        Light {
            name: "p".into(),
            kind: LightKind::Point,
            position: Vec3::new(0.0, 2.0, 0.0),
            direction: Vec3::NEG_Y,
            color: Vec3::new(1.0, 0.5, 0.25),
            intensity: 100.0,
            range,
            source: LightSource::Config { index: 0 },
        }
    }

    #[test]
    fn point_lights_fall_off_with_the_inverse_square() {
        let mut tests = LightTests::default();
        let at = |d: f32| incident(&point(None), Vec3::new(0.0, 2.0 - d, 0.0), &mut LightTests::default()).unwrap();
        assert_eq!(at(1.0).irradiance, DVec3::new(100.0, 50.0, 25.0));
        assert!((at(2.0).irradiance.x - 25.0).abs() < 1e-9);
        assert_eq!(at(1.0).to_light, Vec3::Y);
        let touching = incident(&point(None), Vec3::new(0.0, 2.0, 0.0), &mut tests).unwrap();
        assert!((touching.irradiance.x - 1e6).abs() < 1.0, "clamped at 1 cm");
    }

    #[test]
    fn range_cuts_off_smoothly() {
        let light = point(Some(4.0));
        let mut tests = LightTests::default();
        assert!(incident(&light, Vec3::new(0.0, -2.0, 0.0), &mut tests).is_none());
        let near = incident(&light, Vec3::new(0.0, 1.0, 0.0), &mut tests).unwrap();
        assert!((near.irradiance.x - 100.0 * (1.0 - 1.0 / 256.0)).abs() < 1e-9);
        assert!(range_window(3.999, 4.0) < 0.01);
    }

    #[test]
    fn spot_cones_ramp_from_outer_to_inner() {
        assert_eq!(spot_falloff(1.0, 0.2, 0.6), 1.0);
        assert_eq!(spot_falloff(0.6f32.cos() - 1e-3, 0.2, 0.6), 0.0);
        let mid = spot_falloff(0.4f32.cos(), 0.2, 0.6);
        assert!(mid > 0.0 && mid < 1.0);
        let mut spot = point(None);
        spot.kind = LightKind::Spot { inner_cone: 0.2, outer_cone: 0.6 };
        let mut tests = LightTests::default();
        assert!(incident(&spot, Vec3::new(0.0, 1.0, 0.0), &mut tests).is_some());
        assert!(incident(&spot, Vec3::new(5.0, 1.0, 0.0), &mut tests).is_none(), "outside the cone");
        assert_eq!(tests.spot_cone_tests, 2);
    }
}
