//! The live view (`lpnnd view SCENE`, `lpnnd --watch DIR --serve`): a small read-only HTTP server
//! for a page that draws the level and its probes in 3D (three.js, shipped inside the binary) and
//! follows the daemon's events.
//!
//! Routes, all `GET` (or `HEAD`):
//!
//! | path | what |
//! |---|---|
//! | `/` and `/assets/…` | the page, its script and style, three.js and its licence (embedded) |
//! | `/api/scenes` | the served scenes with their state and last placement (JSON) |
//! | `/api/events` | Server-Sent Events: each daemon event, the JSON `--events json` prints |
//! | `/files/<path>` | a served scene, or a buffer or image one references ([`files::Scope::file_at`]) |
//! | `/probes/<scene path>` | that scene's probe file |
//! | `/api/inside/<scene path>` | the ELPs its placement rejected as inside geometry (JSON; computed on request) |
//! | `/eval/<scene path>` | the evaluation points `lpnnd eval` wrote beside its probe file, with each one's error |
//! | `/plots/<kind>/<scene path>` | `<stem>.accuracy.svg` or `<stem>.pareto.svg` beside the scene, where `report accuracy` wrote them |
//!
//! Safety: the server listens on a loopback address unless told otherwise ([`Serve::public`]),
//! serves only what [`files`] allows, changes nothing, sends no CORS header (so other sites'
//! scripts cannot read it) and, on loopback, answers only requests addressed to a loopback host
//! name (a DNS-rebinding page's requests carry its own). Oversized or malformed requests get a
//! 4xx. This module is the only user of `tiny_http`.

pub mod files;
mod inside;
mod status;

use crate::daemon::Event;
use crossbeam_channel::{Receiver, Sender};
use files::{Refusal, Scope};
use std::io::Write;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tiny_http::{Header, Method, Request, Response, StatusCode};

/// `--serve` without an address.
pub const DEFAULT_ADDRESS: &str = "127.0.0.1:7878";

/// The longest request target served (a scene path is far shorter).
const MAX_URL_BYTES: usize = 2048;
/// The most header bytes a request may carry.
const MAX_HEADER_BYTES: usize = 16 * 1024;
/// Event streams open at once; each holds a thread.
const MAX_STREAMS: usize = 32;
/// A comment line this often keeps an idle event stream open and finds closed ones.
const KEEP_ALIVE: Duration = Duration::from_secs(15);

/// Where to listen.
#[derive(Clone, Copy, Debug)]
pub struct Serve {
    pub addr: SocketAddr,
    /// Allow an address other than loopback (`--serve-public`).
    pub public: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    #[error("--serve {0}: not a loopback address; anyone who can reach it would see your levels, so add --serve-public to serve other machines")]
    NotLoopback(SocketAddr),
    #[error("--serve {addr}: cannot listen: {why}")]
    Listen { addr: SocketAddr, why: String },
}

/// A running server; dropping it stops it.
pub struct View {
    server: Arc<tiny_http::Server>,
    addr: SocketAddr,
    events: Sender<Event>,
}

impl View {
    pub fn start(scope: Scope, serve: Serve) -> Result<View, ViewError> {
        if !serve.addr.ip().is_loopback() {
            if !serve.public {
                return Err(ViewError::NotLoopback(serve.addr));
            }
            tracing::warn!("serving on {}, not a loopback address: anyone who can reach it sees the levels under {}", serve.addr, scope.root().display());
        }
        let server = tiny_http::Server::http(serve.addr).map_err(|e| ViewError::Listen { addr: serve.addr, why: e.to_string() })?;
        let addr = server.server_addr().to_ip().ok_or_else(|| ViewError::Listen { addr: serve.addr, why: "not an IP socket".into() })?;
        let server = Arc::new(server);
        let shared = Arc::new(Shared { scope, loopback: addr.ip().is_loopback(), statuses: Mutex::default(), finding_inside: Mutex::default(), streams: Mutex::default() });
        let (events, received) = crossbeam_channel::unbounded();
        let for_events = shared.clone();
        std::thread::spawn(move || follow_events(&for_events, &received));
        let for_requests = server.clone();
        std::thread::spawn(move || {
            for request in for_requests.incoming_requests() {
                respond(&shared, request);
            }
        });
        tracing::info!("live view: http://{addr}/");
        Ok(View { server, addr, events })
    }

    /// The address listened on (the port chosen, where `--serve` gave port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Where the daemon sends its events for the page.
    pub fn listener(&self) -> Sender<Event> {
        self.events.clone()
    }
}

impl Drop for View {
    fn drop(&mut self) {
        self.server.unblock();
    }
}

struct Shared {
    scope: Scope,
    /// Listening on loopback: only requests for a loopback host name are answered.
    loopback: bool,
    statuses: Mutex<status::Statuses>,
    /// Held while the ELPs inside geometry are found for a request: one at a time, so requests
    /// cannot pile up work.
    finding_inside: Mutex<()>,
    /// The open event streams, each fed JSON lines.
    streams: Mutex<Vec<Sender<String>>>,
}

/// Records each event for the scene list and passes it to every open stream.
fn follow_events(shared: &Shared, events: &Receiver<Event>) {
    for event in events {
        shared.statuses.lock().unwrap_or_else(|p| p.into_inner()).record(&event);
        let Ok(line) = serde_json::to_string(&event) else { continue };
        shared.streams.lock().unwrap_or_else(|p| p.into_inner()).retain(|stream| stream.send(line.clone()).is_ok());
    }
}

/// The page's files, compiled in so the view works offline and from any folder.
const ASSETS: [(&str, &str, &[u8]); 5] = [
    ("index.html", "text/html; charset=utf-8", include_bytes!("page/index.html")),
    ("view.js", "text/javascript; charset=utf-8", include_bytes!("page/view.js")),
    ("view.css", "text/css; charset=utf-8", include_bytes!("page/view.css")),
    ("three.min.js", "text/javascript; charset=utf-8", include_bytes!("page/vendor/three.min.js")),
    ("three-LICENSE.txt", "text/plain; charset=utf-8", include_bytes!("page/vendor/LICENSE")),
];

/// The page loads only its own scripts and data; `blob:` and `data:` are how three.js reads
/// textures and buffers embedded in a glTF.
const CONTENT_SECURITY_POLICY: &str = "default-src 'self'; img-src 'self' blob: data:; connect-src 'self' blob: data:; frame-ancestors 'none'";

fn respond(shared: &Arc<Shared>, request: Request) {
    let url = request.url().to_string();
    let answer = match check(shared, &request) {
        Err(refused) => refused,
        Ok(()) => {
            let target = url.split(['?', '#']).next().unwrap_or_default();
            if target == "/api/events" {
                return stream_events(shared, request);
            }
            if let Some(path) = target.strip_prefix("/api/inside/") {
                // Seconds on a large level: on a thread of its own, so the page stays served.
                let (shared, path) = (shared.clone(), path.to_string());
                std::thread::spawn(move || {
                    let _ = request.respond(inside_geometry(&shared, &path));
                });
                return;
            }
            route(shared, target)
        }
    };
    if answer.status_code().0 >= 400 {
        tracing::debug!("view: {} {url}: {}", request.method(), answer.status_code().0);
    }
    // A client that went away is no concern of the server.
    let _ = request.respond(answer);
}

type Answer = Response<Box<dyn std::io::Read + Send>>;

/// Refuses what this read-only server never answers: long targets, large heads, bodies, other
/// methods, and (on loopback) other host names.
fn check(shared: &Shared, request: &Request) -> Result<(), Answer> {
    if request.url().len() > MAX_URL_BYTES {
        return Err(text(414, "request target too long"));
    }
    let header_bytes: usize = request.headers().iter().map(|h| h.field.as_str().as_str().len() + h.value.as_str().len() + 4).sum();
    if header_bytes > MAX_HEADER_BYTES {
        return Err(text(431, "request headers too large"));
    }
    if !matches!(request.method(), Method::Get | Method::Head) {
        let mut answer = text(405, "the view is read-only: GET and HEAD only");
        answer.add_header(header("Allow", "GET, HEAD"));
        return Err(answer);
    }
    let chunked = request.headers().iter().any(|h| h.field.equiv("Transfer-Encoding"));
    if request.body_length().is_some_and(|n| n > 0) || chunked {
        return Err(text(413, "requests to the view carry no body"));
    }
    if shared.loopback {
        let host = request.headers().iter().find(|h| h.field.equiv("Host")).map(|h| h.value.as_str()).unwrap_or_default();
        if !is_loopback_host(host) {
            return Err(text(403, "this server answers only requests for localhost"));
        }
    }
    Ok(())
}

/// `localhost`, `127.x.x.x` or `[::1]`, with or without a port.
fn is_loopback_host(host: &str) -> bool {
    let name = match host.strip_prefix('[') {
        Some(v6) => v6.split(']').next().unwrap_or_default(),
        None => host.rsplit_once(':').map_or(host, |(name, _)| name),
    };
    name.eq_ignore_ascii_case("localhost") || name.parse::<std::net::IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

fn route(shared: &Shared, target: &str) -> Answer {
    let target = if target == "/" { "/assets/index.html" } else { target };
    if let Some(name) = target.strip_prefix("/assets/") {
        return match ASSETS.iter().find(|(asset, ..)| *asset == name) {
            Some((_, kind, bytes)) => with_type(Response::from_data(*bytes).boxed(), kind),
            None => text(404, "no such asset"),
        };
    }
    if target == "/api/scenes" {
        return with_type(Response::from_data(scene_list(shared)).boxed(), "application/json");
    }
    let file = if let Some(path) = target.strip_prefix("/files/") {
        files::relative_path(path).and_then(|p| shared.scope.file_at(&p))
    } else if let Some(path) = target.strip_prefix("/probes/") {
        files::relative_path(path).and_then(|p| shared.scope.scene_at(&p)).map(|scene| shared.scope.probe_file(&scene))
    } else if let Some(path) = target.strip_prefix("/eval/") {
        files::relative_path(path).and_then(|p| shared.scope.scene_at(&p)).and_then(|scene| shared.scope.eval_file(&scene).ok_or(Refusal::NotServed))
    } else if let Some((kind, path)) = target.strip_prefix("/plots/").and_then(|rest| rest.split_once('/')) {
        files::relative_path(path).and_then(|p| shared.scope.scene_at(&p)).and_then(|scene| shared.scope.plot_file(&scene, kind).ok_or(Refusal::NotServed))
    } else {
        return text(404, "not found");
    };
    match file {
        Ok(path) => match std::fs::File::open(&path) {
            Ok(opened) => with_type(Response::from_file(opened).boxed(), content_type(&path)),
            Err(_) => text(404, "not found"),
        },
        Err(Refusal::BadPath(why)) => text(400, why),
        Err(Refusal::NotServed) => text(404, "not found"),
    }
}

fn inside_geometry(shared: &Shared, path: &str) -> Answer {
    let scene = match files::relative_path(path).and_then(|p| shared.scope.scene_at(&p)) {
        Ok(scene) => scene,
        Err(Refusal::BadPath(why)) => return text(400, why),
        Err(Refusal::NotServed) => return text(404, "not found"),
    };
    let Ok(_one_at_a_time) = shared.finding_inside.try_lock() else { return text(503, "busy finding another scene's ELPs; try again") };
    match inside::inside_geometry(&scene, &shared.scope.probe_file(&scene)) {
        Ok(positions) => with_type(Response::from_data(serde_json::to_vec(&serde_json::json!({ "positions": positions })).expect("positions serialize")).boxed(), "application/json"),
        Err(why) => text(404, &why),
    }
}

/// The served scenes: path relative to the root (for `/files/` and `/probes/`), the absolute path
/// events name them by, and their status.
fn scene_list(shared: &Shared) -> Vec<u8> {
    let statuses = shared.statuses.lock().unwrap_or_else(|p| p.into_inner());
    let root = shared.scope.root();
    let scenes: Vec<serde_json::Value> = shared
        .scope
        .scenes()
        .iter()
        .filter_map(|scene| {
            let relative = scene.strip_prefix(root).ok()?.to_str()?.to_string();
            let status = statuses.of(scene, &shared.scope.probe_file(scene));
            let plots: Vec<&str> = files::PLOT_KINDS.into_iter().filter(|kind| shared.scope.plot_file(scene, kind).is_some()).collect();
            Some(serde_json::json!({ "name": relative, "path": scene.display().to_string(), "status": status, "plots": plots, "eval": eval_state(&shared.scope, scene) }))
        })
        .collect();
    let mode = match shared.scope {
        Scope::Folder { .. } => "watch",
        Scope::Scene { .. } => "view",
    };
    serde_json::to_vec(&serde_json::json!({ "mode": mode, "dir": root.display().to_string(), "scenes": scenes })).expect("JSON values serialize")
}

/// Whether `lpnnd eval` measured the scene's current probe file (`current`), an older one
/// (`stale`: the probes changed since), or never (`null`).
fn eval_state(scope: &Scope, scene: &std::path::Path) -> serde_json::Value {
    let Some(path) = scope.eval_file(scene) else { return serde_json::Value::Null };
    let measured = std::fs::read(&path).ok().and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok()).and_then(|v| v["probes_blake3"].as_str().map(str::to_string));
    let current = std::fs::read(scope.probe_file(scene)).ok().map(|b| blake3::hash(&b).to_hex().to_string());
    (if measured.is_some() && measured == current { "current" } else { "stale" }).into()
}

/// Holds the connection open and writes each event as `data: <json>` (Server-Sent Events), on a
/// thread of its own, until the page goes away.
fn stream_events(shared: &Shared, request: Request) {
    let (tx, rx) = crossbeam_channel::unbounded::<String>();
    {
        let mut streams = shared.streams.lock().unwrap_or_else(|p| p.into_inner());
        // An empty line probes a stream: the thread of one whose page went away has ended.
        streams.retain(|s| s.send(String::new()).is_ok());
        if streams.len() >= MAX_STREAMS {
            let _ = request.respond(text(503, "too many open event streams"));
            return;
        }
        streams.push(tx);
    }
    std::thread::spawn(move || {
        let mut out = request.into_writer();
        let head = "HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\nCache-Control: no-store\r\nX-Content-Type-Options: nosniff\r\nConnection: close\r\n\r\nretry: 1000\n\n";
        let mut sent = out.write_all(head.as_bytes()).and_then(|()| out.flush());
        while sent.is_ok() {
            let chunk = match rx.recv_timeout(KEEP_ALIVE) {
                Ok(line) if line.is_empty() => continue,
                Ok(line) => format!("data: {line}\n\n"),
                Err(crossbeam_channel::RecvTimeoutError::Timeout) => ": keep-alive\n\n".to_string(),
                Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break,
            };
            sent = out.write_all(chunk.as_bytes()).and_then(|()| out.flush());
        }
    });
}

fn content_type(path: &Path) -> &'static str {
    match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("gltf") => "model/gltf+json",
        Some("glb") => "model/gltf-binary",
        Some("json") => "application/json",
        Some("svg") => "image/svg+xml",
        Some("png") => "image/png",
        Some("jpg" | "jpeg") => "image/jpeg",
        _ => "application/octet-stream",
    }
}

fn header(field: &str, value: &str) -> Header {
    Header::from_bytes(field.as_bytes(), value.as_bytes()).expect("the server's own headers are ASCII")
}

/// Every answer's headers: a type, and neither caching, sniffing, framing nor CORS.
fn with_type(mut answer: Answer, kind: &str) -> Answer {
    for (field, value) in [("Content-Type", kind), ("Cache-Control", "no-store"), ("X-Content-Type-Options", "nosniff"), ("Content-Security-Policy", CONTENT_SECURITY_POLICY)] {
        answer.add_header(header(field, value));
    }
    answer
}

fn text(status: u16, message: &str) -> Answer {
    with_type(Response::from_string(format!("{message}\n")).with_status_code(StatusCode(status)).boxed(), "text/plain; charset=utf-8")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loopback_host_names() {
        for host in ["localhost", "localhost:7878", "LOCALHOST:1", "127.0.0.1:7878", "127.1.2.3", "[::1]:7878", "[::1]"] {
            assert!(is_loopback_host(host), "{host}");
        }
        for host in ["", "evil.example:7878", "localhost.evil.example", "10.0.0.1:7878", "[::2]:7878", "0.0.0.0:7878"] {
            assert!(!is_loopback_host(host), "{host}");
        }
    }

    #[test]
    fn another_address_needs_the_flag() {
        let scope = Scope::Folder { root: std::env::temp_dir() };
        let addr: SocketAddr = "0.0.0.0:0".parse().unwrap();
        assert!(matches!(View::start(scope.clone(), Serve { addr, public: false }), Err(ViewError::NotLoopback(_))));
        assert!(View::start(scope, Serve { addr, public: true }).is_ok());
    }
}
