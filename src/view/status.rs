//! What the page's scene list shows: each scene's state, followed from the daemon's events.

use crate::daemon::Event;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// One scene as the page lists it.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct SceneStatus {
    /// `placed`, `queued`, `placing` or `error`.
    pub state: &'static str,
    /// The last error or retry message, while it is the latest news.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// The last `placed` event of this run of the daemon, as `--events json` prints it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub placed: Option<serde_json::Value>,
}

/// Scene path (as events name it) → what its events said last.
#[derive(Debug, Default)]
pub struct Statuses {
    scenes: BTreeMap<String, SceneStatus>,
}

impl Statuses {
    pub fn record(&mut self, event: &Event) {
        let (scene, state, error) = match event {
            Event::Queued { scene, .. } | Event::Cancelled { scene } => (scene, "queued", None),
            Event::Retry { scene, error, .. } => (scene, "queued", Some(error.clone())),
            Event::Started { scene } => (scene, "placing", None),
            Event::Placed { scene, .. } => (scene, "placed", None),
            Event::Error { scene: Some(scene), error } => (scene, "error", Some(error.clone())),
            // A cache error or a warm-up leaves the placement as it was; the rest concern no scene.
            Event::CacheError { .. } | Event::Warmed { .. } | Event::Error { scene: None, .. } | Event::Watching { .. } | Event::Stopped => return,
        };
        let entry = self.scenes.entry(scene.clone()).or_insert(SceneStatus { state, error: None, placed: None });
        entry.state = state;
        entry.error = error;
        if matches!(event, Event::Placed { .. }) {
            entry.placed = serde_json::to_value(event).ok();
        }
    }

    /// The status of `scene`; one no event has named yet is placed if it has a probe file (the
    /// daemon found it up to date) and queued otherwise.
    pub fn of(&self, scene: &Path, probe_file: &Path) -> SceneStatus {
        self.scenes.get(&scene.display().to_string()).cloned().unwrap_or_else(|| SceneStatus {
            state: if probe_file.is_file() { "placed" } else { "queued" },
            error: None,
            placed: None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_latest_event_decides_and_the_last_placement_is_kept() {
        let mut statuses = Statuses::default();
        let scene = Path::new("/levels/a.glb");
        let name = || scene.display().to_string();
        assert_eq!(statuses.of(scene, Path::new("/nonexistent.probes.json")).state, "queued");
        statuses.record(&Event::Started { scene: name() });
        assert_eq!(statuses.of(scene, Path::new("/x")).state, "placing");
        let placed = Event::Placed {
            scene: name(),
            output: "/levels/a.probes.json".into(),
            probes: 7,
            elps: 90,
            cells: 3,
            cells_retraced: 1,
            cells_reused: 2,
            rays: 10,
            rays_traced: 4,
            elps_reshaded: 0,
            elps_replayed: 0,
            records_damaged: 0,
            timings_ms: BTreeMap::from([("total".to_string(), 12.5)]),
        };
        statuses.record(&placed);
        let status = statuses.of(scene, Path::new("/x"));
        assert_eq!((status.state, status.placed.as_ref().map(|p| p["probes"].clone())), ("placed", Some(7.into())));
        statuses.record(&Event::Error { scene: Some(name()), error: "a.glb: broken".into() });
        let status = statuses.of(scene, Path::new("/x"));
        assert_eq!((status.state, status.error.as_deref()), ("error", Some("a.glb: broken")));
        assert!(status.placed.is_some(), "the last good placement is still shown");
    }
}
