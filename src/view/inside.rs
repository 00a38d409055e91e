//! The ELPs a placement rejected as inside geometry, for the page to draw. The probe file keeps
//! only their count, so they are found again with the settings the file records it was made with:
//! the lattice and the validity test alone (at most `validity.rays` rays per ELP, no light).

use crate::config::Config;
use crate::grid::Grid;
use crate::trace::Tracer;
use crate::transport::validity;
use rayon::prelude::*;
use std::path::Path;

/// World positions (scene units, as probe positions are written) of the ELPs of `scene` that
/// the validity test puts inside geometry, under the settings of `probe_file`.
pub fn inside_geometry(scene: &Path, probe_file: &Path) -> Result<Vec<[f64; 3]>, String> {
    #[derive(serde::Deserialize)]
    struct MadeWith {
        settings: Config,
    }
    let bytes = std::fs::read(probe_file).map_err(|e| format!("{}: {e}", probe_file.display()))?;
    let config = serde_json::from_slice::<MadeWith>(&bytes).map_err(|e| format!("{}: no settings to find its ELPs with: {e}", probe_file.display()))?.settings;
    let loaded = crate::scene::load(scene, &config).map_err(|e| e.to_string())?;
    let grid = Grid::for_scene(&loaded, &config).map_err(|e| format!("{}: {e}", scene.display()))?;
    let tracer = Tracer::build(&loaded.triangles);
    let directions = validity::directions(config.validity.rays);
    let limit = config.validity.backface_fraction;
    Ok(grid
        .elps
        .par_iter()
        .filter(|elp| !validity::is_free_space(&loaded, &tracer, elp.position, &directions, limit).0)
        .map(|elp| loaded.frame.to_world(elp.position).to_array())
        .collect())
}
