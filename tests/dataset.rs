//! Training data: the teacher's labels are consistent with its own decimation.

use lpnn::config::{self, Layer};
use lpnn::dataset::{self, budget, BUDGETS};

#[test]
fn labels_follow_the_greedy_removal_order() {
    let dir = tempfile::tempdir().unwrap();
    let level = lpnn::gen::write_levels(dir.path(), 1, 5).unwrap().remove(0);
    let fast = Layer { origin: "test".into(), table: "[grid]\nspacing = 1.0\n[trace]\nrays = 16\nbounces = 1\n[eval]\npoints = 150\nreference_rays = 16".parse().unwrap() };
    let (config, _) = config::for_scene(&level, None, Some(fast)).unwrap();
    let samples = dataset::samples(&level, &config).unwrap();
    let n = samples.rank.len();
    assert!(n > 20, "{n} ELPs");
    assert_eq!((samples.features.len(), samples.ids.len(), samples.kept.len()), (n, n, n));
    // Ranks are the positions 0..n−1 of a permutation, normalised.
    let mut positions: Vec<usize> = samples.rank.iter().map(|r| (r * (n - 1) as f32).round() as usize).collect();
    positions.sort_unstable();
    assert_eq!(positions, (0..n).collect::<Vec<_>>());
    for (b, &fraction) in BUDGETS.iter().enumerate() {
        let kept: Vec<bool> = samples.kept.iter().map(|k| k[b]).collect();
        assert_eq!(kept.iter().filter(|&&k| k).count(), budget(fraction, n), "budget {fraction}");
        // Whatever survives a small budget survives a larger one.
        if b > 0 {
            assert!(samples.kept.iter().all(|k| !k[b - 1] || k[b]));
        }
    }
    dataset::write_scene(dir.path(), "level", &samples).unwrap();
    dataset::write_index(dir.path(), &[dataset::IndexEntry { name: "level".into(), source: level.display().to_string(), split: "train".into(), elps: n }]).unwrap();
    let index = dataset::read_index(dir.path()).unwrap();
    assert_eq!(index.len(), 1);
    let features = std::fs::read(dir.path().join("level/features.npy")).unwrap();
    assert_eq!(features.len() % 64, (n * lpnn::features::FEATURE_COUNT * 4) % 64, "header is padded to 64 bytes");
}
