//! The page in a real browser (headless Chromium, WebGL2 in software): the example level and its
//! probes drawn, the count it reports equal to the probe file's, no console error, and after a
//! save of the level under `--watch` the new probe set shown without a reload. The screenshot
//! is kept (`UPDATE_SCREENSHOT=1` writes the README's, `docs/view.png`).

use super::browser::Browser;
use super::*;

const WIDTH: u32 = 1200;
const HEIGHT: u32 = 760;
/// The 3D view's background (`scene.background` in view.js) and the sidebar's width (view.css).
const BACKGROUND: [u8; 3] = [0x20, 0x24, 0x2a];
const SIDEBAR: u32 = 290;

#[test]
fn the_page_draws_the_example_level_and_follows_a_save() {
    let Some(mut browser) = Browser::launch("the_page_draws_the_example_level_and_follows_a_save", WIDTH, HEIGHT) else { return };
    let dir = tempfile::tempdir().unwrap();
    let scene = copy_example(dir.path());
    // `all` keeps every valid ELP: a placement in about a second, and a move of the pillar
    // changes which ELPs are inside geometry, so the probe set changes where it moved.
    let served = Served::start(&["--watch", dir.path().to_str().unwrap(), "--events", "json", "--method", "all", "--threads", "2", "--debounce-ms", "50"]);
    let first = served.wait("placed", |e| e["event"] == "placed");

    browser.navigate(&served.url("/"));
    assert!(browser.wait_for("window.lpnnView?.ready === true", PATIENCE), "the page never finished loading: {:?}", browser.errors);
    let count = probe_file(dir.path())["probes"].as_array().unwrap().len();
    assert_eq!(first["probes"], count);
    assert_eq!(browser.evaluate("lpnnView.instances"), count, "probe instances drawn");
    assert_eq!(browser.evaluate("document.getElementById('status').dataset.instances"), count.to_string());
    assert!(browser.evaluate("lpnnView.levelMeshes").as_u64().unwrap() > 0, "the level's meshes are in the scene");
    // The rejected ELPs, found again by the server: as many as the probe file counts.
    browser.evaluate("document.getElementById('show-inside').click()");
    let inside = probe_file(dir.path())["elps"]["inside_geometry"].as_u64().unwrap();
    assert!(browser.wait_for(&format!("lpnnView.inside === {inside}"), PATIENCE), "ELPs inside geometry drawn: {}, errors {:?}", browser.evaluate("lpnnView.inside"), browser.errors);
    browser.evaluate("document.getElementById('show-inside').click()");
    // After `lpnnd eval` (few points, few rays: quick), its points with their errors: as many as
    // it measured, coloured by error.
    let eval_dir = tempfile::tempdir().unwrap();
    let small = eval_dir.path().join("small.toml");
    std::fs::write(&small, "[eval]\npoints = 150\nreference_rays = 32\n").unwrap();
    let probes = lpnn::output::default_path(&scene);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_lpnnd"))
        .args(["eval", scene.to_str().unwrap(), "--probes", probes.to_str().unwrap(), "--config", small.to_str().unwrap(), "--json"])
        .output()
        .unwrap();
    assert!(out.status.success(), "lpnnd eval failed: {}", String::from_utf8_lossy(&out.stderr));
    let report: Value = serde_json::from_slice(&out.stdout).unwrap();
    let points: Value = serde_json::from_slice(&std::fs::read(report["points_file"].as_str().unwrap()).unwrap()).unwrap();
    let n_points = points["positions"].as_array().unwrap().len();
    assert_eq!(n_points, report["eval_points"].as_u64().unwrap() as usize);
    assert_eq!(points["lum_smape"].as_array().unwrap().len(), n_points);
    browser.evaluate("document.getElementById('show-eval').disabled = false; document.getElementById('show-eval').click()");
    assert!(browser.wait_for(&format!("lpnnView.evalPoints === {n_points}"), PATIENCE), "evaluation points drawn: {}, errors {:?}", browser.evaluate("lpnnView.evalPoints"), browser.errors);
    browser.evaluate("document.getElementById('show-eval').click()");
    let drawn = drawn_fraction(&browser.screenshot());
    assert!(drawn > 0.15, "only {:.1} % of the 3D view differs from the background", 100.0 * drawn);

    // Marks this page: a reload would lose it.
    browser.evaluate("window.sameDocument = true");
    let camera = browser.evaluate("lpnnView.cameraPosition()");
    let saved = with_pillar_moved(&std::fs::read(&scene).unwrap(), [1.0, 0.0, 0.75]);
    let hash = blake3::hash(&saved).to_hex().to_string();
    save_atomic(&scene, &saved);
    // The placement of these bytes (the first copy's file events may cause one more before it).
    let placed = served.wait("placed after the save", |e| e["event"] == "placed" && probe_file(dir.path())["scene"]["blake3"] == hash.as_str());
    let count = probe_file(dir.path())["probes"].as_array().unwrap().len();
    assert_eq!(placed["probes"], count);
    let shown = format!("lpnnView.sceneHash === '{hash}' && lpnnView.instances === {count}");
    assert!(browser.wait_for(&shown, Duration::from_secs(5)), "the new probe set was not shown within 5 s of its `placed` event: {:?}", browser.evaluate("lpnnView"));
    assert_eq!(browser.evaluate("window.sameDocument"), true, "shown without a reload");
    assert_eq!(browser.evaluate("lpnnView.cameraPosition()"), camera, "the camera stays where it was");
    let change = browser.evaluate("lpnnView.lastChange");
    assert!(change["added"].as_u64().unwrap() > 0 && change["removed"].as_u64().unwrap() > 0, "the moved pillar frees some ELPs and covers others: {change}");

    let shot = browser.screenshot();
    assert!(drawn_fraction(&shot) > 0.15);
    std::fs::write(Path::new(env!("CARGO_TARGET_TMPDIR")).join("view.png"), &shot).unwrap();
    if std::env::var_os("UPDATE_SCREENSHOT").is_some() {
        std::fs::write(Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/view.png"), &shot).unwrap();
    }
    assert!(browser.errors.is_empty(), "console errors: {:#?}", browser.errors);
}

fn probe_file(dir: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(dir.join("two_rooms.probes.json")).unwrap()).unwrap()
}

/// The fraction of the 3D view's pixels (right of the sidebar) that are not the background.
fn drawn_fraction(png: &[u8]) -> f64 {
    let image = image::load_from_memory(png).unwrap().to_rgb8();
    let differs = |p: &image::Rgb<u8>| p.0.iter().zip(BACKGROUND).map(|(&a, b)| a.abs_diff(b) as u32).sum::<u32>() > 24;
    let (mut drawn, mut all) = (0usize, 0usize);
    for (_, _, pixel) in image.enumerate_pixels().filter(|(x, _, _)| *x >= SIDEBAR) {
        all += 1;
        drawn += usize::from(differs(pixel));
    }
    drawn as f64 / all.max(1) as f64
}

/// The same GLB with its `pillar` node translated: a save of the level as an editor makes it.
fn with_pillar_moved(glb: &[u8], translation: [f64; 3]) -> Vec<u8> {
    let u32_at = |i: usize| u32::from_le_bytes(glb[i..i + 4].try_into().unwrap()) as usize;
    let json_len = u32_at(12);
    let mut json: Value = serde_json::from_slice(&glb[20..20 + json_len]).unwrap();
    let pillar = json["nodes"].as_array_mut().unwrap().iter_mut().find(|n| n["name"] == "pillar").expect("the example has a pillar");
    pillar["translation"] = serde_json::json!(translation);
    let mut json = serde_json::to_vec(&json).unwrap();
    while !json.len().is_multiple_of(4) {
        json.push(b' ');
    }
    let rest = &glb[20 + json_len..];
    let mut out = Vec::new();
    out.extend_from_slice(&glb[..8]);
    out.extend_from_slice(&((12 + 8 + json.len() + rest.len()) as u32).to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json);
    out.extend_from_slice(rest);
    out
}
