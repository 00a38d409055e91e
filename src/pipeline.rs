//! One placement, start to finish: the pipeline in the order it runs. `lpnnd place` calls it
//! once; the daemon calls it for every scene that changed.

use crate::cache::{CacheStats, KeptPaths, Store};
use crate::config::Config;
use crate::features::{self, FeatureVector};
use crate::grid::{Grid, GridError};
use crate::output::{self, DeringReport, ElpCounts, Probe, ProbeFile};
use crate::sh::Sh9Rgb;
use crate::scene::{self, gltf::SceneError, Scene};
use crate::eval::EvalSet;
use crate::model::{Model, ModelError};
use crate::select::{self, Method, SelectError, Selection};
use crate::trace::{LazyTracer, Tracer, Tracers};
use crate::transport::{self, plan::EffectsPlan, Bake};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

#[derive(Debug, thiserror::Error)]
pub enum PlaceError {
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error("{scene}: {source}")]
    Grid { scene: String, source: GridError },
    #[error("{scene}: the scene is empty and no [volume] is set, so there is nowhere to put evaluation points")]
    NoVolume { scene: String },
    #[error("{scene}: {source}")]
    Select { scene: String, source: SelectError },
    /// [`Progress::cancelled`] said so; what was traced by then is in the cache.
    #[error("{scene}: cancelled")]
    Cancelled { scene: String },
    #[error(transparent)]
    Model(#[from] ModelError),
}

/// Everything a placement computed, for callers that want more than the file.
pub struct Placement {
    pub scene: Scene,
    pub grid: Grid,
    pub plan: EffectsPlan,
    pub bake: Bake,
    /// Every ELP's features ([`Placement::features`]), made when first asked for: of the
    /// methods, only the model's reads them.
    features: std::sync::OnceLock<Vec<FeatureVector>>,
    /// The settings the bake was made with (what the features read).
    config: Config,
    /// The evaluation points, for the methods that measure candidates against them.
    pub eval: Option<EvalSet>,
    /// The probes kept (indices into `grid.elps`) and what the method knows about them.
    pub selection: Selection,
    pub file: ProbeFile,
    /// What the cache reused and re-traced, when the bake used one.
    pub cache: Option<CacheStats>,
}

impl Placement {
    /// Every ELP's `lpnn-42` features, in grid order (made on the first call where the method
    /// did not need them).
    pub fn features(&self) -> &[FeatureVector] {
        self.features.get_or_init(|| features::extract(&self.scene, &self.grid, &self.bake, &self.config))
    }
}

/// Told how far a long stage has got (a progress bar on a terminal, events in the daemon).
pub trait Progress: Sync {
    fn start(&self, stage: &'static str, total: u64);
    fn advance(&self, done: u64);
    fn finish(&self);
    /// Whether the result is no longer wanted (a newer save, a stop): a cached bake then stops
    /// between cells, keeping what it traced, a decimation between rounds, and the placement
    /// between stages.
    fn cancelled(&self) -> bool {
        false
    }
}

/// Reports nothing.
pub struct Silent;

impl Progress for Silent {
    fn start(&self, _: &'static str, _: u64) {}
    fn advance(&self, _: u64) {}
    fn finish(&self) {}
}

pub fn place(scene_path: &Path, config: &Config, method: Method) -> Result<Placement, PlaceError> {
    place_with_progress(scene_path, config, method, &Silent)
}

pub fn place_with_progress(scene_path: &Path, config: &Config, method: Method, progress: &dyn Progress) -> Result<Placement, PlaceError> {
    place_cached(scene_path, config, method, progress, None)
}

/// [`place_with_progress`], taking what it can of the bake from `cache` (same result, faster).
pub fn place_cached(scene_path: &Path, config: &Config, method: Method, progress: &dyn Progress, cache: Option<&Store>) -> Result<Placement, PlaceError> {
    place_reusing(scene_path, config, method, progress, cache, None)
}

/// What the daemon keeps in memory of each level's last placement to make the next one faster:
/// its loaded glTF (reused while its files hold the same bytes), its BVH (reused while the
/// triangles are the same, edited where a few changed), its ELPs' shading records (an edit of
/// colours or lights re-shades from them), the objective greedy and rounds decimate against
/// (reused while the scene's files and every setting but selection's and output's are the same:
/// a new budget traces nothing) and its probes' tetrahedralization (reused while the probes are
/// where they were). None changes a result.
#[derive(Default)]
pub struct Kept {
    pub tracers: Tracers,
    pub paths: KeptPaths,
    meshes: Mutex<HashMap<PathBuf, ([u8; 32], output::Tetrahedra)>>,
    /// Each level's glTF as last loaded (before the side-car's lights), with the key of the bytes
    /// it was loaded from (a side-car edit, a light moved, parses nothing) and its geometry (a
    /// recolour reads only the materials).
    loaded: Mutex<HashMap<PathBuf, KeptLoad>>,
    /// Each level's last objective, with the key of what made it ([`objective_key`]) and its
    /// points' shading records (`None` past `cache.kept_records_mb`).
    objectives: Mutex<HashMap<PathBuf, KeptObjective>>,
    /// How many objectives were shaded from kept records instead of traced.
    objectives_reshaded: std::sync::atomic::AtomicUsize,
}

struct KeptObjective {
    key: [u8; 32],
    set: EvalSet,
    records: Option<crate::cache::points::PointRecords>,
}

/// Makes an objective, given the records kept of the last one.
type ObjectiveMaker<'a> = &'a mut dyn FnMut(Option<crate::cache::points::PointRecords>) -> Option<(EvalSet, crate::cache::points::PointRecords, crate::cache::points::Made)>;

/// A glTF as loaded: the key of its files' bytes, the scene, its geometry.
type KeptLoad = ([u8; 32], Arc<Scene>, Arc<scene::gltf::Geometry>);

impl Kept {
    /// A `Kept` whose bakes leave their store writes for [`KeptPaths::flush`], so that the
    /// caller (the daemon) writes the probe file first (but a level's first bake, which writes
    /// its cells while it traces: [`crate::cache::bake`]).
    pub fn deferring_store_writes() -> Kept {
        Kept { paths: KeptPaths::deferring_writes(), ..Kept::default() }
    }

    /// Forgets what is kept of the scene at `path` (it is gone).
    pub fn forget(&self, path: &Path) {
        self.tracers.forget(path);
        self.paths.forget(path);
        self.meshes.lock().unwrap_or_else(|p| p.into_inner()).remove(path);
        self.loaded.lock().unwrap_or_else(|p| p.into_inner()).remove(path);
        self.objectives.lock().unwrap_or_else(|p| p.into_inner()).remove(path);
    }

    /// [`scene::load`], from the glTF kept of `path` if its files hold the bytes it was loaded
    /// from, or with its geometry if only materials changed. A load is kept only if the files
    /// were the same before and after it (no save meanwhile), so a kept scene is always the one
    /// its key names. Also returns that key, if the files held the same bytes throughout.
    fn load(&self, path: &Path, config: &Config) -> Result<(Scene, Option<[u8; 32]>), SceneError> {
        let key = source_key(path, config.unit_scale);
        let kept = self.loaded.lock().unwrap_or_else(|p| p.into_inner()).get(path).cloned();
        let (mut scene, key) = match kept {
            Some((k, scene, _)) if Some(k) == key => (Scene::clone(&scene), key),
            kept => {
                let (scene, geometry) = scene::gltf::load_reusing(path, config.unit_scale, kept.as_ref().map(|(_, _, g)| g))?;
                let key = key.filter(|&k| source_key(path, config.unit_scale) == Some(k));
                if let Some(key) = key {
                    self.loaded.lock().unwrap_or_else(|p| p.into_inner()).insert(path.to_path_buf(), (key, Arc::new(scene.clone()), geometry));
                }
                (scene, key)
            }
        };
        scene.add_config_lights(&config.lights);
        Ok((scene, key))
    }

    /// The objective kept for `path` if it was made from the same files (`source`, their key) and
    /// settings, or else `make`'s, given the records kept of the last one; kept with its records.
    fn objective(&self, path: &Path, source: Option<[u8; 32]>, config: &Config, make: ObjectiveMaker) -> Option<EvalSet> {
        let key = source.map(|source| objective_key(source, config));
        let objectives = || self.objectives.lock().unwrap_or_else(|p| p.into_inner());
        let records = match objectives().get_mut(path) {
            Some(kept) if Some(kept.key) == key => return Some(kept.set.clone()),
            kept => kept.and_then(|k| k.records.take()),
        };
        let (set, records, made) = make(records)?;
        if made != crate::cache::points::Made::Traced {
            self.objectives_reshaded.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
        if let Some(key) = key {
            // Within what `cache.kept_records_mb` leaves of the level's ELP records.
            let bytes = records.heap_bytes();
            let budget = (config.cache.kept_records_mb as usize * (1 << 20)).saturating_sub(self.paths.scene_bytes(path));
            tracing::debug!("{}: the objective {made:?}; its shading records hold {:.0} MB, {}", path.display(), bytes as f64 / 1e6, if bytes <= budget { "kept" } else { "past the budget: dropped" });
            let records = Some(records).filter(|_| bytes <= budget);
            objectives().insert(path.to_path_buf(), KeptObjective { key, set: set.clone(), records });
        }
        Some(set)
    }

    /// How many objectives were shaded from the records kept of the last one instead of traced.
    pub fn objectives_reshaded(&self) -> usize {
        self.objectives_reshaded.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// The tetrahedralization of `positions` if it is the one kept for `scene` (the mesh is a
    /// function of the point set alone).
    fn mesh(&self, scene: &Path, positions: &[glam::Vec3]) -> Option<output::Tetrahedra> {
        let meshes = self.meshes.lock().unwrap_or_else(|p| p.into_inner());
        meshes.get(scene).filter(|(key, _)| *key == positions_key(positions)).map(|(_, mesh)| mesh.clone())
    }

    fn keep_mesh(&self, scene: &Path, positions: &[glam::Vec3], mesh: &output::Tetrahedra) {
        self.meshes.lock().unwrap_or_else(|p| p.into_inner()).insert(scene.to_path_buf(), (positions_key(positions), mesh.clone()));
    }
}

/// What a glTF's load reads: the unit scale, the file's bytes and those of every file it refers
/// to (`None` where one cannot be read).
fn source_key(path: &Path, unit_scale: f64) -> Option<[u8; 32]> {
    let mut h = blake3::Hasher::new();
    h.update(&unit_scale.to_le_bytes());
    h.update(&std::fs::read(path).ok()?);
    for file in scene::gltf::referenced_files(path) {
        h.update(file.as_os_str().as_encoded_bytes());
        h.update(&std::fs::read(&file).ok()?);
    }
    Some(*h.finalize().as_bytes())
}

/// What an objective is made of: the scene's files (`source`, their key) and every setting but
/// those only selection and output read.
fn objective_key(source: [u8; 32], config: &Config) -> [u8; 32] {
    let mut settings = serde_json::to_value(config).expect("settings serialise");
    if let Some(sections) = settings.as_object_mut() {
        sections.remove("select");
        sections.remove("output");
    }
    let mut h = blake3::Hasher::new();
    h.update(&source);
    h.update(settings.to_string().as_bytes());
    *h.finalize().as_bytes()
}

/// Every position's bits, in order.
fn positions_key(positions: &[glam::Vec3]) -> [u8; 32] {
    let mut h = blake3::Hasher::new();
    for c in positions.iter().flat_map(|p| p.to_array()) {
        h.update(&c.to_le_bytes());
    }
    *h.finalize().as_bytes()
}

/// [`place_cached`], also reusing what `kept` holds of the scene's last placement and keeping
/// this one's.
pub fn place_reusing(scene_path: &Path, config: &Config, method: Method, progress: &dyn Progress, cache: Option<&Store>, kept: Option<&Kept>) -> Result<Placement, PlaceError> {
    let mut timings = BTreeMap::new();
    let mut stage = |name: &'static str, ms: f64| {
        tracing::debug!("{name}: {ms:.1} ms");
        timings.insert(name, ms);
    };

    let t = Instant::now();
    let (scene, source) = match kept {
        Some(kept) => kept.load(scene_path, config)?,
        None => (scene::load(scene_path, config)?, None),
    };
    for warning in &scene.warnings {
        tracing::warn!("{}: {warning}", scene_path.display());
    }
    stage("load", ms_since(t));

    // Built when first needed: a cached bake that reuses every cell, and the features, never trace.
    let tracer = match kept {
        Some(kept) => kept.tracers.lazy(scene_path, &scene.triangles),
        None => LazyTracer::new(&scene.triangles),
    };

    let (grid, plan) = grid_and_plan(scene_path, &scene, config)?;
    for line in plan.summary() {
        tracing::info!("effects: {line}");
    }

    let t = Instant::now();
    progress.start("trace", grid.elps.len() as u64);
    let elp_done = || progress.advance(1);
    let (bake, cache_stats) = match cache {
        Some(store) => crate::cache::bake(store, kept.map(|k| &k.paths), &scene, &tracer, &grid, config, &plan, &elp_done, &|| progress.cancelled())
            .ok_or_else(|| PlaceError::Cancelled { scene: scene_path.display().to_string() })?,
        None => (transport::bake(&scene, tracer.get(), &grid, config, &plan, &elp_done), None),
    };
    progress.finish();
    let scene_name = || scene_path.display().to_string();
    let given_up = || match progress.cancelled() {
        true => Err(PlaceError::Cancelled { scene: scene_name() }),
        false => Ok(()),
    };
    given_up()?;
    // The BVH is built inside the first stage that needs it (this one, or the evaluation points'
    // after a fully reused bake), and reported as a stage of its own.
    let mut bvh_counted = false;
    let mut bvh_built_now = |tracer: &LazyTracer| match tracer.build_ms() {
        Some(ms) if !std::mem::replace(&mut bvh_counted, true) => ms,
        _ => 0.0,
    };
    let store_ms = match &cache_stats {
        Some(s) => {
            stage("cache_read", s.read_ms);
            stage("cache_write", s.write_ms);
            s.read_ms + s.write_ms
        }
        None => 0.0,
    };
    stage("trace", ms_since(t) - bvh_built_now(&tracer) - store_ms);

    let features = std::sync::OnceLock::new();
    if matches!(method, Method::Model { .. }) {
        let t = Instant::now();
        features.get_or_init(|| features::extract(&scene, &grid, &bake, config));
        stage("features", ms_since(t));
    }

    let eval = match method.needs_eval() {
        true => {
            let objective_config = crate::eval::for_objective(config, bake.elps.iter().filter(|e| e.valid).count());
            let config = &*objective_config;
            // Timed only where it is made (a kept one costs nothing).
            let mut made_ms = None;
            let eval = match kept {
                // With the points' records, so that an edit of colours or lights re-shades them.
                Some(kept) => kept.objective(scene_path, source, config, &mut |records| {
                    let t = Instant::now();
                    let mut made = None;
                    let set = evaluation(&scene, config, |volume| {
                        let (points, eps, reference_config) = crate::eval::objective_inputs(&scene, tracer.get(), volume, config);
                        let (reference, records, how) = crate::cache::points::light_at(&scene, tracer.get(), &eps, &reference_config, &plan, records);
                        made = Some((records, how));
                        EvalSet { points, reference, reference_noise: Default::default() }
                    });
                    made_ms = Some(ms_since(t));
                    set.zip(made).map(|(set, (records, how))| (set, records, how))
                }),
                None => {
                    let t = Instant::now();
                    let set = objective_set(&scene, tracer.get(), config, &plan);
                    made_ms = Some(ms_since(t));
                    set
                }
            };
            if let Some(ms) = made_ms {
                stage("eval_points", ms - bvh_built_now(&tracer));
            }
            Some(eval.ok_or_else(|| PlaceError::NoVolume { scene: scene_name() })?)
        }
        false => None,
    };
    given_up()?;

    let mut model = match method {
        Method::Model { .. } => {
            let t = Instant::now();
            let model = Model::open(config.select.model_path())?;
            stage("model_load", ms_since(t));
            Some(model)
        }
        _ => None,
    };

    // Timed alone (inference included), so methods compare side by side on the same bake.
    let t = Instant::now();
    let scores = match &mut model {
        Some(model) => {
            let features = features.get().expect("made for the model above");
            Some(model.score(&select::candidates(&bake.elps).iter().map(|&i| features[i]).collect::<Vec<_>>())?)
        }
        None => None,
    };
    let selection = select::select(&grid, &bake.elps, method, eval.as_ref(), scores.as_deref(), progress).map_err(|source| PlaceError::Select { scene: scene_name(), source })?;
    stage("placement", ms_since(t));
    // A decimation stops early when cancelled: what it kept is then not a placement.
    given_up()?;
    let selected = &selection.kept;

    let n_valid = selection.candidates.len();
    tracing::info!(
        "{}: {} ELPs, {} valid, {} inside geometry; {} probes kept ({:?})",
        scene_path.display(),
        grid.elps.len(),
        n_valid,
        grid.elps.len() - n_valid,
        selected.len(),
        method
    );
    let t = Instant::now();
    let positions: Vec<glam::Vec3> = selected.iter().map(|&i| grid.elps[i].position).collect();
    let (tetrahedra, tetrahedra_error) = match kept.and_then(|k| k.mesh(scene_path, &positions)) {
        Some(mesh) => (Some(mesh), None),
        None => match crate::tetra::Tetrahedralization::new(&positions) {
            Ok(mesh) => {
                let mesh = output::Tetrahedra { cells: mesh.tetrahedra().to_vec(), hull_faces: mesh.hull_faces().to_vec() };
                if let Some(kept) = kept {
                    kept.keep_mesh(scene_path, &positions, &mesh);
                }
                (Some(mesh), None)
            }
            Err(e) => {
                tracing::warn!("{}: no tetrahedralization in the probe file: {e}", scene_path.display());
                (None, Some(e.to_string()))
            }
        },
    };
    stage("tetrahedralize", ms_since(t));
    if let Some(ms) = tracer.build_ms() {
        stage("bvh", ms);
    }
    let (probe_sh, deringing) = probe_sh(selected, &bake, config.output.dering);
    let probes = selected
        .iter()
        .zip(probe_sh)
        .enumerate()
        .map(|(k, (&i, sh))| Probe {
            position: scene.frame.to_world(grid.elps[i].position).to_array(),
            sh: sh.to_array(),
            score: selection.scores.as_ref().map(|s| s[k]),
        })
        .collect();
    let file = ProbeFile {
        format: output::FORMAT,
        version: output::VERSION,
        scene: output::SceneId {
            file: scene_path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
            blake3: scene.source_hash.clone(),
        },
        units: output::Units::new(config.unit_scale),
        sh_basis: output::ShBasis::default(),
        settings: config.clone(),
        effects: output::Effects { plan: plan.clone(), work: bake.work.clone() },
        elps: ElpCounts { total: grid.elps.len(), valid: n_valid, inside_geometry: grid.elps.len() - n_valid },
        method,
        objective_points: eval.as_ref().map(|e| e.points.len()),
        deringing,
        tetrahedra,
        tetrahedra_error,
        probes,
        run: output::Run {
            timings_ms: timings,
            threads: rayon::current_num_threads(),
            versions: BTreeMap::from([("lpnnd", env!("CARGO_PKG_VERSION")), ("features", features::FEATURE_LAYOUT)]),
        },
    };
    if let Some(kept) = kept {
        kept.tracers.keep(scene_path, &tracer);
    }
    drop(tracer);
    Ok(Placement { scene, grid, plan, bake, features, config: config.clone(), eval, selection, file, cache: cache_stats })
}

/// The ELP lattice over `scene` and the effects it calls for.
fn grid_and_plan(scene_path: &Path, scene: &Scene, config: &Config) -> Result<(Grid, EffectsPlan), PlaceError> {
    let grid = Grid::for_scene(scene, config).map_err(|source| PlaceError::Grid { scene: scene_path.display().to_string(), source })?;
    let plan = EffectsPlan::new(scene, config, transport::reach(scene, &grid));
    Ok((grid, plan))
}

/// Makes what `kept` holds of a scene's placement (its ELPs' shading records, and its BVH where
/// the bake traces) from the cache, without placing it: the daemon warms each level whose probe
/// file was up to date at start, so that the first edit costs what later ones do.
pub fn warm(scene_path: &Path, config: &Config, progress: &dyn Progress, cache: &Store, kept: &Kept) -> Result<(), PlaceError> {
    let (scene, _) = kept.load(scene_path, config)?;
    let tracer = kept.tracers.lazy(scene_path, &scene.triangles);
    let (grid, plan) = grid_and_plan(scene_path, &scene, config)?;
    crate::cache::bake(cache, Some(&kept.paths), &scene, &tracer, &grid, config, &plan, &|| (), &|| progress.cancelled()).ok_or_else(|| PlaceError::Cancelled { scene: scene_path.display().to_string() })?;
    kept.paths.flush(cache, scene_path).iter().for_each(|e| tracing::warn!("{e}"));
    kept.tracers.keep(scene_path, &tracer);
    Ok(())
}

/// Builds into `kept` the BVH of the scene at `scene_path`, unless one of its triangles is kept
/// already (or one of an earlier version, which is edited instead): the daemon does this once a
/// placement is out, while it waits, so that the level's first edit that traces a ray does not
/// build one (0.1–0.3 s on zdm2) after its save (an edit saved meanwhile waits for this build).
pub fn keep_tracer(scene_path: &Path, config: &Config, kept: &Kept) -> Result<(), PlaceError> {
    let (scene, _) = kept.load(scene_path, config)?;
    kept.tracers.build(scene_path, &scene.triangles);
    Ok(())
}

fn ms_since(start: Instant) -> f64 {
    start.elapsed().as_secs_f64() * 1e3
}

/// Evaluation points over the scene's probe volume with their traced reference and its noise;
/// `None` without a volume (an empty scene with no `[volume]`).
pub fn eval_set(scene: &Scene, tracer: &Tracer, config: &Config, plan: &EffectsPlan) -> Option<EvalSet> {
    evaluation(scene, config, |volume| EvalSet::build(scene, tracer, volume, config, plan))
}

/// [`eval_set`] without the noise estimate: what an error-driven method decimates against.
pub fn objective_set(scene: &Scene, tracer: &Tracer, config: &Config, plan: &EffectsPlan) -> Option<EvalSet> {
    evaluation(scene, config, |volume| EvalSet::objective(scene, tracer, volume, config, plan))
}

fn evaluation(scene: &Scene, config: &Config, build: impl FnOnce(crate::scene::Aabb) -> EvalSet) -> Option<EvalSet> {
    let volume = crate::grid::volume_local(scene, config)?;
    let eval = build(volume);
    if eval.points.len() < config.eval.points as usize {
        tracing::warn!("only {} of {} evaluation points fit in the free space of the volume", eval.points.len(), config.eval.points);
    }
    Some(eval)
}

/// The SH written for each selected ELP: as traced, or windowed so its irradiance is never negative.
fn probe_sh(selected: &[usize], bake: &Bake, dering: bool) -> (Vec<Sh9Rgb>, Option<DeringReport>) {
    let traced = || selected.iter().map(|&i| bake.elps[i].sh);
    if !dering {
        return (traced().collect(), None);
    }
    let normals = crate::sampling::fibonacci_sphere(DERING_NORMALS);
    let mut report = DeringReport { window: "heat kernel exp(-t*l*(l+1)), smallest t over 1024 normals", probes_windowed: 0, max_strength: 0.0, max_peak_irradiance_loss: 0.0 };
    let sh = traced()
        .map(|sh| match sh.dering_irradiance(&normals) {
            Some(d) => {
                if d.strength > 0.0 {
                    report.probes_windowed += 1;
                    report.max_strength = report.max_strength.max(d.strength);
                    report.max_peak_irradiance_loss = report.max_peak_irradiance_loss.max(d.peak_irradiance_loss);
                }
                d.sh
            }
            // Only a negative mean radiance has no window; transport never produces one.
            None => sh,
        })
        .collect();
    (sh, Some(report))
}

/// Normals over which deringing guarantees non-negative irradiance (pins the window to ~1e-4).
const DERING_NORMALS: usize = 1024;
