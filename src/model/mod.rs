//! The learned importance model: an ONNX network scoring every ELP from its features, run with
//! ONNX Runtime (`ort`; this module is its only user).
//!
//! A model reads `[1, N, F]` float32 features and writes `[1, N, 1]` scores. It declares what it
//! reads in its ONNX `metadata_props`: `lpnn.feature_layout` (`lpnn-42`, or `lpnn-30`, its first
//! 30 columns) and `lpnn.feature_count`. A model without them is accepted only with the paper's
//! width of 30, read as the paper's layout, which `lpnn-30` reproduces index for index (this is
//! how the LPNN authors' published model runs). Anything else is refused with the reason, before
//! any scoring.

pub mod runtime;

use crate::features::{FeatureVector, FEATURE_LAYOUT, LAYOUTS, PAPER_COUNT, PAPER_LAYOUT};
use ort::session::{builder::GraphOptimizationLevel, Session};
use ort::value::Tensor;
use std::path::{Path, PathBuf};

/// Metadata keys a model uses to declare its input.
pub const LAYOUT_KEY: &str = "lpnn.feature_layout";
pub const COUNT_KEY: &str = "lpnn.feature_count";

#[derive(Debug, thiserror::Error)]
#[error("model {path}: {message}")]
pub struct ModelError {
    pub path: PathBuf,
    pub message: String,
}

/// A loaded model, ready to score.
pub struct Model {
    path: PathBuf,
    session: Session,
    input: String,
    /// What the model says it reads (or the paper's layout, for a model that says nothing).
    pub layout: String,
    /// Its input width: the first `width` columns of the full feature vector.
    width: usize,
    /// `true` when the layout was assumed from the input width alone.
    pub layout_assumed: bool,
}

/// The model built into lpnnd: `models/lpnn.onnx` when lpnnd was compiled (its card is
/// `models/README.md`).
pub const BUILTIN: &[u8] = include_bytes!("../../models/lpnn.onnx");
/// What the built-in model is called in messages.
pub const BUILTIN_NAME: &str = "built-in models/lpnn.onnx";

impl Model {
    /// The model at `path`, or the built-in one for `None`.
    pub fn open(path: Option<&Path>) -> Result<Model, ModelError> {
        match path {
            Some(path) => Model::load(path),
            None => Model::from_bytes(BUILTIN, Path::new(BUILTIN_NAME)),
        }
    }

    pub fn load(path: &Path) -> Result<Model, ModelError> {
        let bytes = std::fs::read(path).map_err(|e| ModelError {
            path: path.to_path_buf(),
            message: if e.kind() == std::io::ErrorKind::NotFound { "no such file".into() } else { format!("cannot read it: {e}") },
        })?;
        Model::from_bytes(&bytes, path)
    }

    /// A model from its ONNX bytes; `path` names it in messages.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Model, ModelError> {
        let err = |message: String| ModelError { path: path.to_path_buf(), message };
        let environment = runtime::environment().map_err(err)?;
        let threads = rayon::current_num_threads();
        let session = Session::builder(environment)
            .and_then(|b| b.with_optimization_level(GraphOptimizationLevel::All).map_err(Into::into))
            .and_then(|b| b.with_intra_threads(threads).map_err(Into::into))
            .and_then(|mut b| b.commit_from_memory(bytes))
            .map_err(|e| err(format!("ONNX Runtime cannot load it: {e}")))?;
        let [input] = session.inputs() else { return Err(err(format!("has {} inputs; lpnnd feeds exactly one, [1, N, F] float32", session.inputs().len()))) };
        let [_] = session.outputs() else { return Err(err(format!("has {} outputs; lpnnd reads exactly one, [1, N, 1]", session.outputs().len()))) };
        let width = match input.dtype().tensor_shape().map(|s| s.to_vec()) {
            Some(shape) if shape.len() == 3 => shape[2],
            other => return Err(err(format!("input '{}' has shape {other:?}; lpnnd feeds [1, N, F]", input.name()))),
        };
        let metadata = session.metadata().map_err(|e| err(format!("cannot read its metadata: {e}")))?;
        let declared = (metadata.custom(LAYOUT_KEY), metadata.custom(COUNT_KEY));
        drop(metadata);
        let (layout, layout_assumed) = match declared {
            (Some(layout), count) => {
                if let Some(count) = count.filter(|c| c.parse::<i64>().ok() != Some(width)) {
                    return Err(err(format!("declares {count} features but its input is {width} wide")));
                }
                (layout, false)
            }
            (None, _) => (PAPER_LAYOUT.to_string(), true),
        };
        let Some(&(_, known_width)) = LAYOUTS.iter().find(|(name, count)| *name == layout && *count as i64 == width) else {
            let known: Vec<String> = LAYOUTS.iter().map(|(name, count)| format!("'{name}' ({count} features)")).collect();
            return Err(err(format!(
                "reads feature layout '{layout}' ({width} features); this lpnnd computes {}\n  hint: use a model trained for '{FEATURE_LAYOUT}' (models/README.md)",
                known.join(" and ")
            )));
        };
        if layout_assumed {
            tracing::warn!("model {}: declares no feature layout; reading its {PAPER_COUNT} inputs as the paper's layout ({PAPER_LAYOUT})", path.display());
        }
        Ok(Model { path: path.to_path_buf(), input: input.name().to_string(), session, layout, layout_assumed, width: known_width })
    }

    /// One score per ELP, in input order.
    pub fn score(&mut self, features: &[FeatureVector]) -> Result<Vec<f32>, ModelError> {
        let err = |message: String| ModelError { path: self.path.clone(), message };
        if features.is_empty() {
            return Ok(Vec::new());
        }
        let flat: Vec<f32> = features.iter().flat_map(|f| &f[..self.width]).copied().collect();
        let tensor = Tensor::from_array(([1usize, features.len(), self.width], flat)).map_err(|e| err(format!("cannot build the input tensor: {e}")))?;
        let outputs = self.session.run(ort::inputs![self.input.as_str() => tensor]).map_err(|e| err(format!("inference failed: {e}")))?;
        let (shape, scores) = outputs[0].try_extract_tensor::<f32>().map_err(|e| err(format!("output is not float32 scores: {e}")))?;
        if scores.len() != features.len() {
            return Err(err(format!("returned shape {:?} for {} ELPs; expected [1, N, 1]", shape.to_vec(), features.len())));
        }
        Ok(scores.to_vec())
    }
}
