//! The effects plan, proven: for each effect it can skip, a scene lacking that effect, traced
//! as planned and with every effect forced on (`trace.force_effects`). The planned run must do
//! none of the effect's work (the work counters) and give the forced run's light: exactly,
//! since a skipped effect adds exactly zero and enabling an effect never shifts another's random
//! numbers, or within the documented bound where the skip is an estimate (`bounces = "auto"`).
//! The time each skip saves: `cargo bench --bench effects`.

#[path = "effects/scenes.rs"]
mod scenes;

use lpnn::eval::metric::Errors;
use lpnn::pipeline::place;
use lpnn::select::Method;
use lpnn::transport::plan::{Channels, EffectsPlan, AUTO_BOUNCE_THRESHOLD, MAX_AUTO_BOUNCES};
use lpnn::transport::Work;

/// What a test expects of its case.
struct Expect {
    /// Whether the plan skipped the effect.
    skipped: fn(&EffectsPlan) -> bool,
    /// The work counted for the effect (judged by the planned run's plan); the planned run must
    /// do none of it.
    work: fn(&Work, &EffectsPlan) -> u64,
    /// Whether the forced run shows that work (a light beyond its range is dropped by the range
    /// test before anything is counted, so forcing it on costs nothing countable).
    forced_does_work: bool,
    /// Largest relative difference allowed between the two runs' light (the measuring stick's
    /// relative RMSE): 0 where a skipped effect adds exactly zero, bit for bit.
    tolerance: f64,
}

const EXACT: f64 = 0.0;

fn shadow_rays(work: &Work) -> u64 {
    work.shadow_rays.iter().sum()
}

fn check(effect: &str, expect: Expect) {
    let dir = tempfile::tempdir().unwrap();
    let case = scenes::cases(dir.path(), 0.5, 32).into_iter().find(|c| c.effect == effect).expect("a case for the effect");
    let planned = place(&case.scene, &case.planned, Method::All).unwrap();
    let forced = place(&case.scene, &case.forced, Method::All).unwrap();
    assert!((expect.skipped)(&planned.plan), "{effect}: the plan runs it: {:#?}", planned.plan);
    assert!(!(expect.skipped)(&forced.plan), "{effect}: forcing does not turn it on");
    let work = (expect.work)(&planned.bake.work, &planned.plan);
    let forced_work = (expect.work)(&forced.bake.work, &planned.plan);
    assert_eq!(work, 0, "{effect}: the planned run did its work: {:?}", planned.bake.work);
    assert!(!expect.forced_does_work || forced_work > 0, "{effect}: the forced run shows no work either, so the counter proves nothing: {:?}", forced.bake.work);
    assert_eq!(planned.bake.work.primary_rays, forced.bake.work.primary_rays, "{effect}: the same paths");
    let sh = |p: &lpnn::pipeline::Placement| p.bake.elps.iter().map(|e| e.sh).collect::<Vec<_>>();
    let errors = Errors::between(&sh(&planned), &sh(&forced));
    let difference = errors.lum_rel_rmse.max(errors.chroma_rel_rmse);
    println!("{effect}: {forced_work} units of its work skipped; light differs by {difference:.2e} (allowed {:.0e})", expect.tolerance);
    if expect.tolerance == EXACT {
        for (a, b) in planned.bake.elps.iter().zip(&forced.bake.elps) {
            assert_eq!(a, b, "{effect}: a skipped effect must add exactly zero");
        }
        assert_eq!(planned.features(), forced.features(), "{effect}: features");
    } else {
        assert!(difference <= expect.tolerance, "{effect}: {difference:e} > {:e}", expect.tolerance);
    }
}

#[test]
fn lights_out_of_reach_or_black_are_skipped_exactly() {
    check("lights out of reach or black", Expect {
        skipped: |p| !p.lights[1].enabled && !p.lights[2].enabled,
        work: |w, _| w.shadow_rays[1] + w.shadow_rays[2],
        forced_does_work: true,
        tolerance: EXACT,
    });
}

#[test]
fn emission_is_skipped_exactly_when_nothing_emits() {
    check("emission", Expect { skipped: |p| !p.emission.enabled, work: |w, _| w.emission_terms, forced_does_work: true, tolerance: EXACT });
}

#[test]
fn the_sky_is_skipped_exactly_when_there_is_none() {
    check("sky", Expect { skipped: |p| !p.sky.enabled, work: |w, _| w.sky_terms, forced_does_work: true, tolerance: EXACT });
}

#[test]
fn spot_cones_are_skipped_exactly_when_no_spot_light_is_in_use() {
    check("spot cones", Expect { skipped: |p| !p.spot_cones.enabled, work: |w, _| w.spot_cone_tests, forced_does_work: true, tolerance: EXACT });
}

#[test]
fn direct_light_at_probes_is_skipped_exactly_when_no_punctual_light_is_in_use() {
    check("direct light at probes", Expect { skipped: |p| !p.probe_direct_light.enabled, work: |w, _| shadow_rays(w), forced_does_work: true, tolerance: EXACT });
}

#[test]
fn a_grey_scene_is_traced_in_one_channel_exactly() {
    check("one channel (grey)", Expect { skipped: |p| p.channels == Channels::Luminance, work: |w, _| u64::from(w.channels - 1), forced_does_work: true, tolerance: EXACT });
}

#[test]
fn shading_is_skipped_exactly_when_nothing_emits_light() {
    check("shading (nothing emits)", Expect {
        skipped: |p| !p.shading.enabled,
        work: |w, _| w.bounce_rays + shadow_rays(w) + w.emission_terms + w.sky_terms,
        forced_does_work: true,
        tolerance: EXACT,
    });
}

#[test]
fn auto_bounces_skip_only_what_would_add_less_than_one_percent() {
    // The skipped bounces are the tail of the plan's geometric-series estimate, which it stops
    // where the next bounce would add less than 1 % of the light so far.
    check("bounces (auto)", Expect {
        skipped: |p| p.bounces.count < MAX_AUTO_BOUNCES,
        // Bounce rays beyond the planned count: at most one per path per planned bounce.
        work: |w, p| w.bounce_rays.saturating_sub(w.primary_rays * u64::from(p.bounces.count)),
        forced_does_work: true,
        tolerance: AUTO_BOUNCE_THRESHOLD,
    });
}
