//! The light field's arithmetic: deringing a lone directional light (the worst case for L2
//! ringing) and summing many Monte Carlo samples.

use super::*;
use glam::{IVec3, Vec3};
use lpnn::pipeline::place;
use lpnn::sampling::{fibonacci_sphere, probe_rotation};
use lpnn::select::{Method, Stop};
use lpnn::sh::{basis_f64, Sh9Rgb};
use proptest::prelude::*;

/// Normals to check irradiance on: far denser than the 1024 the deringing itself uses, and
/// turned so they do not coincide with those.
fn dense_normals() -> Vec<Vec3> {
    let turn = probe_rotation(IVec3::new(7, -3, 11), 42);
    fibonacci_sphere(50_000).into_iter().map(|n| (turn * n).normalize()).collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(16))]

    /// One directional light, any direction, 1e-6 to 1e9 lux, in empty space: after the
    /// pipeline's deringing (`output.dering`) the probe's irradiance is non-negative in every
    /// direction, and the contrast it costs, which the file reports, is ~21 % of the peak.
    #[test]
    fn deringing_a_lone_directional_light_leaves_no_negative_irradiance(direction in prop::array::uniform3(-1.0f64..1.0), log_lux in -6.0f64..9.0) {
        prop_assume!(glam::DVec3::from(direction).length() > 0.1);
        let dir = tempfile::tempdir().unwrap();
        let config = settings(&format!(
            "[volume]\nmin = [0.0, 0.0, 0.0]\nmax = [0.0, 0.0, 0.0]\n[trace]\nrays = 8\n[output]\ndering = true\n\
             [[lights]]\ntype = \"directional\"\ndirection = [{:?}, {:?}, {:?}]\nintensity = {:e}\n",
            direction[0], direction[1], direction[2], 10f64.powf(log_lux)
        ));
        let p = place(&write_glb(dir.path(), "empty.glb", &GltfBuilder::new()), &config, Method::All).unwrap();
        let sh = Sh9Rgb::from_array(p.file.probes[0].sh);
        let normals = dense_normals();
        let peak = normals.iter().map(|&n| sh.irradiance(n).max_element()).fold(0.0f32, f32::max);
        let darkest = normals.iter().map(|&n| sh.irradiance(n).min_element()).fold(f32::INFINITY, f32::min);
        let report = p.file.deringing.as_ref().unwrap();
        println!("directional light {direction:?}, {:.1e} lux: darkest irradiance {:.2e} of the peak; contrast given up {:.1} %", 10f64.powf(log_lux), darkest / peak, 100.0 * report.max_peak_irradiance_loss);
        prop_assert!(darkest >= 0.0, "irradiance {darkest} (peak {peak})");
        // Sh9Rgb::dering_irradiance documents 20.6 % for a delta light, whatever its direction.
        prop_assert!((report.max_peak_irradiance_loss - 0.206).abs() < 0.01, "{report:?}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(8))]

    /// Two or three directional lights: their ringing has isolated minima, which the pipeline's
    /// deringing must find between its 1024 normals too.
    #[test]
    fn deringing_several_directional_lights_leaves_no_negative_irradiance(directions in prop::collection::vec(prop::array::uniform3(-1.0f64..1.0), 2..4), lux in prop::collection::vec(0.1f64..100.0, 3)) {
        prop_assume!(directions.iter().all(|d| glam::DVec3::from(*d).length() > 0.1));
        let lights: String = directions.iter().zip(&lux).map(|(d, e)| format!("[[lights]]\ntype = \"directional\"\ndirection = [{:?}, {:?}, {:?}]\nintensity = {e:?}\n", d[0], d[1], d[2])).collect();
        let config = settings(&format!("[volume]\nmin = [0.0, 0.0, 0.0]\nmax = [0.0, 0.0, 0.0]\n[trace]\nrays = 8\n[output]\ndering = true\n{lights}"));
        let dir = tempfile::tempdir().unwrap();
        let p = place(&write_glb(dir.path(), "empty.glb", &GltfBuilder::new()), &config, Method::All).unwrap();
        let sh = Sh9Rgb::from_array(p.file.probes[0].sh);
        let darkest = dense_normals().iter().map(|&n| sh.irradiance(n).min_element()).fold(f32::INFINITY, f32::min);
        prop_assert!(darkest >= 0.0, "irradiance {darkest}");
    }
}

/// Σ terms by pairwise (cascade) summation: error O(ε·log n·Σ|t|) against sequential O(ε·n·Σ|t|).
fn pairwise_sum(terms: &[f64]) -> f64 {
    match terms.len() {
        0 => 0.0,
        1..=8 => terms.iter().sum(),
        n => pairwise_sum(&terms[..n / 2]) + pairwise_sum(&terms[n / 2..]),
    }
}

#[test]
fn a_quarter_million_rays_accumulate_like_a_pairwise_reference() {
    // Inside a closed box that emits radiance 1 and reflects nothing, every path carries exactly
    // 1, so the bake's coefficients are 4π/N · Σ Y_i(ω) over its own ray directions, which the
    // reference sums again from the documented directions (the ELP's rotated Fibonacci set).
    const RAYS: usize = 1 << 18;
    let dir = tempfile::tempdir().unwrap();
    let mut b = GltfBuilder::new();
    let glow = b.material(&MaterialDesc { emissive: [1.0; 3], ..MaterialDesc::diffuse("glow", [0.0; 3]) });
    let (corners, indices) = inward_box([-1.0; 3], [1.0; 3]);
    add_mesh(&mut b, "glow", Placing::PLAIN, &corners, &indices, glow);
    let config = settings(&format!("[volume]\nmin = [0.0, 0.0, 0.0]\nmax = [0.0, 0.0, 0.0]\n[trace]\nrays = {RAYS}\n"));
    let p = place(&write_glb(dir.path(), "glow.glb", &b), &config, Method::All).unwrap();
    assert_eq!(p.bake.work.emission_terms, RAYS as u64, "one emission term per ray");
    let baked = p.bake.elps[0].sh.to_array();

    let rotation = probe_rotation(p.grid.elps[0].id, config.trace.seed);
    let terms: Vec<[f64; 9]> = fibonacci_sphere(RAYS).iter().map(|&d| basis_f64((rotation * d).normalize().as_dvec3())).collect();
    let scale = 4.0 * std::f64::consts::PI / RAYS as f64;
    let mut f32_excess = 0.0f64;
    for i in 0..9 {
        let column: Vec<f64> = terms.iter().map(|t| t[i]).collect();
        let reference = pairwise_sum(&column) * scale;
        let magnitude = column.iter().map(|t| t.abs()).sum::<f64>() * scale;
        // The bake sums in f64, in ray order: within n·ε·Σ|t| ≈ 6e-11·Σ|t| in the worst case
        // (much less in practice), then rounds to f32 (half an ulp of the result).
        let tolerance = 6e-11 * magnitude + 0.5 * f64::from(f32::EPSILON) * reference.abs();
        let error = (f64::from(baked[3 * i]) - reference).abs();
        assert!(error <= tolerance, "coefficient {i}: {} vs {reference} (tolerance {tolerance:e})", baked[3 * i]);
        assert_eq!(baked[3 * i], baked[3 * i + 2], "a grey box is grey");
        // The tolerance is tight enough to catch an f32 accumulator.
        let in_f32 = column.iter().fold(0.0f32, |sum, &t| sum + t as f32);
        f32_excess = f32_excess.max((f64::from(in_f32) * scale - reference).abs() / tolerance);
    }
    println!("{RAYS} rays: the bake matches the pairwise reference; an f32 sum would miss it by up to {f32_excess:.0}× the tolerance");
    assert!(f32_excess > 1.0);
}

#[test]
fn greedys_running_error_after_hundreds_of_removals_matches_a_fresh_evaluation() {
    // Greedy keeps its error as a running sum, adding each removal's change in loss; over ~700
    // removals that must not drift from the error of the kept probes measured from scratch.
    let dir = tempfile::tempdir().unwrap();
    let at = Placing::PLAIN;
    let mut config = room_settings(at, "");
    config.eval.points = 300;
    config.eval.reference_rays = 64;
    let p = place(&room(dir.path(), "room.glb", at, 30.0), &config, Method::Greedy { stop: Stop::at_budget(30) }).unwrap();
    let decimation = p.selection.decimation.as_ref().unwrap();
    let positions: Vec<_> = p.selection.kept.iter().map(|&i| p.grid.elps[i].position).collect();
    let sh: Vec<_> = p.selection.kept.iter().map(|&i| p.bake.elps[i].sh).collect();
    let fresh = p.eval.as_ref().unwrap().error_of(&positions, &sh).unwrap().lum_smape;
    let drift = (decimation.final_error - fresh).abs();
    println!("{} removals: running error {}, fresh {fresh}, apart by {drift:.1e}", decimation.removals.len(), decimation.final_error);
    assert!(decimation.removals.len() > 500);
    // Both sum the same SMAPE terms in f64; only the f32 rounding of the interpolated SH (1e-7
    // relative) separates them. A drifting running sum would not stay inside that.
    assert!(drift < 1e-7 * fresh, "{drift:e}");
}
