//! Generated levels go through the real loader and transport: they must be sound levels.

use lpnn::config::{self, Layer};
use lpnn::pipeline::place;
use lpnn::select::Method;

#[test]
fn generated_levels_load_bake_and_have_inside_and_outside() {
    let dir = tempfile::tempdir().unwrap();
    let paths = lpnn::gen::write_levels(dir.path(), 4, 11).unwrap();
    assert_eq!(paths.len(), 4);
    for path in paths {
        let fast = Layer { origin: "test".into(), table: "[trace]\nrays = 16\nbounces = 1\n[grid]\nspacing = 1.0".parse().unwrap() };
        let (config, layers) = config::for_scene(&path, None, Some(fast)).unwrap();
        assert_eq!(layers.len(), 2, "the side-car is found");
        let p = place(&path, &config, Method::All).unwrap();
        assert!(p.file.elps.valid > 0 && p.file.elps.inside_geometry > 0, "{}: {:?}", path.display(), (p.file.elps.valid, p.file.elps.inside_geometry));
        assert!(p.scene.closed.iter().all(|&c| c), "{}: every generated solid is watertight", path.display());
        assert!(p.features().iter().flatten().all(|f| f.is_finite()));
    }
}
