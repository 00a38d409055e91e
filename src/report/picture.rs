//! A picture of a placement: the level seen from above at three-quarters, traced by the project's
//! own [`Tracer`], with the probes drawn as discs coloured by score.
//!
//! Cutaway, so the inside of closed rooms shows: a camera ray passes through every surface it
//! meets from behind (the inside of a near wall, a ceiling seen from above, the inner faces of a
//! wall that the cut opens), and through everything above a horizontal cut just under the top of
//! the scene's bounds (a roof or ceiling modelled with its face upwards). Only front faces below
//! the cut are drawn.
//!
//! Probes are depth-tested against that geometry by their centres: a probe whose centre the camera
//! cannot see is not drawn at all (a faded ghost would read as a probe in front of the wall), a
//! seen one is drawn whole, over the surfaces beside it, as a marker of constant look. Of the four
//! three-quarter views, the one that sees the most probes is drawn.
//!
//! One primary ray per pixel and no randomness: the same inputs give the same bytes, whatever the
//! thread count.

use crate::scene::{Aabb, Scene};
use crate::trace::{Hit, Ray, Tracer};
use glam::{vec3, Vec3};
use image::{Rgb, RgbImage};
use rayon::prelude::*;

/// Vertical field of view.
const FOV_Y_DEG: f32 = 40.0;
/// Camera elevation above the horizon (y is up, as in glTF).
const ELEVATION_DEG: f32 = 60.0;
/// The four three-quarter views, as azimuths from +z towards +x: the one that sees the most probes
/// is drawn (the first of equals), as a level's open side differs from level to level.
const AZIMUTHS_DEG: [f32; 4] = [35.0, 125.0, 215.0, 305.0];
/// Empty screen around the projected bounds, as a fraction of the image.
const MARGIN: f32 = 0.04;
/// Everything above `max.y − CUT_FRACTION × height` is left out.
const CUT_FRACTION: f32 = 0.08;
/// A ray gives up (background) after passing this many culled surfaces.
const MAX_SKIPPED_SURFACES: usize = 64;
/// Probe disc radius in world units relative to the bounds' diagonal, clamped on screen.
const PROBE_RADIUS_REL: f32 = 0.008;
const PROBE_RADIUS_MIN_PX: f32 = 2.5;
const PROBE_RADIUS_MAX_REL_HEIGHT: f32 = 0.015;
/// The colour of probes without scores.
pub const UNSCORED_PROBE: Rgb<u8> = Rgb([255, 120, 30]);
const OUTLINE: Rgb<u8> = Rgb([255, 255, 255]);
const BACKGROUND: Rgb<u8> = Rgb([40, 42, 48]);

/// Viridis at nine even steps (sRGB): perceptually even, dark purple (low) to yellow (high).
const VIRIDIS: [[u8; 3]; 9] = [
    [68, 1, 84],
    [71, 45, 123],
    [59, 82, 139],
    [44, 114, 142],
    [33, 144, 140],
    [39, 173, 129],
    [93, 200, 99],
    [170, 220, 50],
    [253, 231, 37],
];

/// The colormap at `score` (clamped to 0..1; NaN counts as 0).
pub fn score_colour(score: f32) -> Rgb<u8> {
    let x = if score.is_nan() { 0.0 } else { score.clamp(0.0, 1.0) } * (VIRIDIS.len() - 1) as f32;
    let i = (x.floor() as usize).min(VIRIDIS.len() - 2);
    let f = x - i as f32;
    Rgb(std::array::from_fn(|c| (VIRIDIS[i][c] as f32 * (1.0 - f) + VIRIDIS[i + 1][c] as f32 * f).round() as u8))
}

/// A pinhole camera looking at the centre of the bounds, far enough that all eight corners fit.
struct Camera {
    eye: Vec3,
    forward: Vec3,
    right: Vec3,
    up: Vec3,
    /// Pixels per unit of `tan(angle)` off the axis.
    focal_px: f32,
    width: u32,
    height: u32,
}

impl Camera {
    fn looking_at(bounds: &Aabb, azimuth_deg: f32, width: u32, height: u32) -> Camera {
        let (elevation, azimuth) = (ELEVATION_DEG.to_radians(), azimuth_deg.to_radians());
        let to_eye = vec3(elevation.cos() * azimuth.sin(), elevation.sin(), elevation.cos() * azimuth.cos());
        let forward = -to_eye;
        let right = forward.cross(Vec3::Y).normalize();
        let up = right.cross(forward);
        let centre = (bounds.min + bounds.max) * 0.5;
        let tan_y = (FOV_Y_DEG.to_radians() * 0.5).tan() * (1.0 - 2.0 * MARGIN);
        let tan_x = tan_y * width as f32 / height as f32;
        // A corner at offset p projects inside when |p·right| / (d + p·forward) ≤ tan_x (same for up).
        let distance = (0..8)
            .map(|k| {
                let corner = vec3(
                    if k & 1 == 0 { bounds.min.x } else { bounds.max.x },
                    if k & 2 == 0 { bounds.min.y } else { bounds.max.y },
                    if k & 4 == 0 { bounds.min.z } else { bounds.max.z },
                );
                let p = corner - centre;
                (p.dot(right).abs() / tan_x).max(p.dot(up).abs() / tan_y) - p.dot(forward)
            })
            .fold(f32::MIN_POSITIVE, f32::max);
        let focal_px = height as f32 * 0.5 / (FOV_Y_DEG.to_radians() * 0.5).tan();
        Camera { eye: centre + to_eye * distance, forward, right, up, focal_px, width, height }
    }

    /// The ray through the centre of pixel `(x, y)` (y down).
    fn ray(&self, x: u32, y: u32) -> Ray {
        let sx = (x as f32 + 0.5 - self.width as f32 * 0.5) / self.focal_px;
        let sy = (self.height as f32 * 0.5 - y as f32 - 0.5) / self.focal_px;
        Ray::new(self.eye, (self.forward + sx * self.right + sy * self.up).normalize())
    }

    /// Pixel coordinates (continuous, y down) and distance from the eye; `None` behind the camera.
    fn project(&self, p: Vec3) -> Option<(f32, f32, f32)> {
        let d = p - self.eye;
        let z = d.dot(self.forward);
        (z > 0.0).then(|| {
            let x = self.width as f32 * 0.5 + d.dot(self.right) / z * self.focal_px;
            let y = self.height as f32 * 0.5 - d.dot(self.up) / z * self.focal_px;
            (x, y, d.length())
        })
    }
}

/// The first surface the cutaway shows along `ray`.
fn visible_hit(tracer: &Tracer, cut_y: f32, mut ray: Ray) -> Option<Hit> {
    for _ in 0..MAX_SKIPPED_SURFACES {
        let hit = tracer.closest_hit(&ray)?;
        if hit.front && ray.at(hit.t).y <= cut_y {
            return Some(hit);
        }
        // The same ray gives the same t for this triangle, so starting just past it skips it.
        ray.tmin = hit.t.next_up();
    }
    None
}

/// Whether the cutaway seen from `eye` shows the point `p`.
fn sees(tracer: &Tracer, cut_y: f32, eye: Vec3, p: Vec3) -> bool {
    Ray::segment(eye, p, 1e-6).is_none_or(|ray| visible_hit(tracer, cut_y, ray).is_none())
}

/// Diffuse albedo under a headlight, a light from above and an ambient term: not physical, only
/// enough that walls, floors and furniture read apart.
fn shade(scene: &Scene, ray: &Ray, hit: &Hit) -> Vec3 {
    let triangle = &scene.triangles[hit.triangle as usize];
    let albedo = scene.materials.get(triangle.material as usize).map_or(Vec3::ONE, |m| m.albedo);
    let n = triangle.normal_raw().normalize_or_zero();
    let headlight = n.dot(-ray.dir).max(0.0);
    let overhead = n.dot(vec3(0.3, 1.0, 0.2).normalize()).max(0.0);
    albedo * (0.25 + 0.5 * headlight + 0.35 * overhead)
}

fn linear_to_srgb(c: f32) -> u8 {
    let c = c.clamp(0.0, 1.0);
    let s = if c <= 0.003_130_8 { 12.92 * c } else { 1.055 * c.powf(1.0 / 2.4) - 0.055 };
    (s * 255.0).round() as u8
}

/// A probe on screen.
struct Disc {
    x: f32,
    y: f32,
    radius_px: f32,
    distance: f32,
    colour: Rgb<u8>,
}

/// Renders the level from [`Camera::looking_at`] its bounds with `probes` (local frame) drawn on
/// it, coloured by `scores` (0..1, one per probe) with a colour bar in the lower right corner, or
/// all in [`UNSCORED_PROBE`] without scores. Panics if `scores` is not one per probe.
pub fn render(scene: &Scene, tracer: &Tracer, probes: &[Vec3], scores: Option<&[f32]>, width: u32, height: u32) -> RgbImage {
    assert!(scores.is_none_or(|s| s.len() == probes.len()), "one score per probe");
    let (width, height) = (width.max(1), height.max(1));
    let bounds = if scene.bounds.is_empty() { Aabb { min: Vec3::splat(-1.0), max: Vec3::ONE } } else { scene.bounds };
    let cut_y = bounds.max.y - CUT_FRACTION * bounds.size().y;
    let views = AZIMUTHS_DEG.map(|azimuth| {
        let camera = Camera::looking_at(&bounds, azimuth, width, height);
        let shown: Vec<bool> = probes.par_iter().map(|&p| sees(tracer, cut_y, camera.eye, p)).collect();
        (camera, shown)
    });
    // Reversed, as `max_by_key` keeps the last of equals.
    let (camera, shown) = views.iter().rev().max_by_key(|(_, shown)| shown.iter().filter(|&&s| s).count()).expect("four views");
    let world_radius = PROBE_RADIUS_REL * bounds.size().length();
    let max_radius_px = (PROBE_RADIUS_MAX_REL_HEIGHT * height as f32).max(PROBE_RADIUS_MIN_PX);
    let discs: Vec<Disc> = probes
        .iter()
        .enumerate()
        .filter(|&(i, _)| shown[i])
        .filter_map(|(i, &p)| {
            let (x, y, distance) = camera.project(p)?;
            let radius_px = (world_radius * camera.focal_px / distance).clamp(PROBE_RADIUS_MIN_PX, max_radius_px);
            let colour = scores.map_or(UNSCORED_PROBE, |s| score_colour(s[i]));
            Some(Disc { x, y, radius_px, distance, colour })
        })
        .collect();

    let rows: Vec<Vec<Rgb<u8>>> = (0..height)
        .into_par_iter()
        .map(|y| {
            let py = y as f32 + 0.5;
            let row_discs: Vec<&Disc> = discs.iter().filter(|d| (py - d.y).abs() <= d.radius_px).collect();
            (0..width)
                .map(|x| {
                    let px = x as f32 + 0.5;
                    // The nearest disc covering the pixel; `min_by` keeps the first of equals.
                    let disc = row_discs
                        .iter()
                        .filter(|d| (px - d.x).hypot(py - d.y) <= d.radius_px)
                        .min_by(|a, b| a.distance.total_cmp(&b.distance));
                    if let Some(d) = disc {
                        return if (px - d.x).hypot(py - d.y) > d.radius_px - 1.0 { OUTLINE } else { d.colour };
                    }
                    let ray = camera.ray(x, y);
                    match visible_hit(tracer, cut_y, ray) {
                        Some(hit) => Rgb(shade(scene, &ray, &hit).to_array().map(linear_to_srgb)),
                        None => BACKGROUND,
                    }
                })
                .collect()
        })
        .collect();
    let mut image = RgbImage::from_fn(width, height, |x, y| rows[y as usize][x as usize]);
    if scores.is_some() {
        draw_colour_bar(&mut image);
    }
    image
}

/// A horizontal colour bar in the lower right corner, low scores on the left, framed in white.
fn draw_colour_bar(image: &mut RgbImage) {
    let (w, h) = image.dimensions();
    let bar_w = (w / 4).max(8);
    let bar_h = (h / 30).max(4);
    let pad = (h / 40).max(2);
    let (Some(x0), Some(y0)) = (w.checked_sub(bar_w + pad), h.checked_sub(bar_h + pad)) else { return };
    for y in y0..y0 + bar_h {
        for x in x0..x0 + bar_w {
            let frame = x == x0 || y == y0 || x == x0 + bar_w - 1 || y == y0 + bar_h - 1;
            let score = (x - x0) as f32 / (bar_w - 1) as f32;
            image.put_pixel(x, y, if frame { OUTLINE } else { score_colour(score) });
        }
    }
}
