//! lpnn: light-probe placement for real-time global illumination, after the LPNN method.
//!
//! The modules read as the pipeline ([`pipeline::place`] runs it in order): a [`scene`] is loaded
//! with its [`config`], a world-anchored [`grid`] of candidate probes (ELPs) is laid over it, rays
//! are [`trace`]d against it, the light [`transport`] projects what each ELP sees into spherical
//! harmonics ([`sh`], with the direction sets of [`sampling`]), [`features`] describe each ELP,
//! [`select`] keeps some of them, and [`output`] writes the probe file. Beside the pipeline,
//! [`eval`] measures a probe set against a traced reference, interpolating it over a Delaunay
//! tetrahedralization ([`tetra`]) as engines do, and [`report`] compares methods with it. The
//! [`daemon`] keeps probe files up to date as levels are saved, and [`view`] serves a page that shows
//! them in 3D.

// Module docs explain the code behind them and link its private items: they are meant to be built
// with `cargo doc --document-private-items`, where those links resolve.
#![allow(rustdoc::private_intra_doc_links)]

pub mod config;
pub mod scene;
pub mod grid;
pub mod trace;
pub mod sampling;
pub mod sh;
pub mod transport;
pub mod features;
pub mod model;
pub mod select;
pub mod output;
pub mod tetra;
pub mod eval;
pub mod cache;
pub mod pipeline;
pub mod daemon;
pub mod gen;
pub mod dataset;
pub mod report;
pub mod view;

/// mimalloc rather than the system allocator: a bake and an edit's replay allocate per ELP
/// and per path from every thread, where glibc's malloc spent a tenth of an edit's time.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;
