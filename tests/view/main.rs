//! The live view as a user meets it: the real `lpnnd view` and `lpnnd --watch DIR --serve`
//! binaries, asked over HTTP for what they should and should not serve (`server`), and the page
//! opened in headless Chromium, drawing the example level and following a save (`live`).

mod browser;
mod live;
mod server;

use serde_json::Value;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

const LPNND: &str = env!("CARGO_BIN_EXE_lpnnd");

/// How long to wait for the server or an event before the test fails (a deadline, not a measurement).
const PATIENCE: Duration = Duration::from_secs(60);

/// A running `lpnnd` serving the view, and (for `--watch`) its events.
struct Served {
    child: Child,
    addr: SocketAddr,
    events: Receiver<Value>,
}

impl Served {
    /// `lpnnd ARGS… --serve 127.0.0.1:0`, once it says where it listens.
    fn start(args: &[&str]) -> Served {
        let mut child = Command::new(LPNND).args(args).args(["--serve", "127.0.0.1:0"]).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
        let (addr_tx, addr_rx) = std::sync::mpsc::channel();
        let stderr = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                // "lpnnd: serving http://ADDR/ …" (view) or "lpnnd: live view at http://ADDR/" (watch).
                if let Some((_, rest)) = line.split_once("http://") {
                    let _ = addr_tx.send(rest.split('/').next().unwrap().parse::<SocketAddr>().unwrap());
                }
            }
        });
        let (event_tx, events) = std::sync::mpsc::channel();
        let stdout = child.stdout.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if event_tx.send(serde_json::from_str(&line).unwrap()).is_err() {
                    break;
                }
            }
        });
        let addr = addr_rx.recv_timeout(PATIENCE).expect("lpnnd says where it serves the view");
        Served { child, addr, events }
    }

    /// Waits for the first event (from now on) that `want` accepts.
    fn wait(&self, what: &str, mut want: impl FnMut(&Value) -> bool) -> Value {
        let deadline = Instant::now() + PATIENCE;
        loop {
            let event = self.events.recv_timeout(deadline.saturating_duration_since(Instant::now())).unwrap_or_else(|_| panic!("no {what} event"));
            if want(&event) {
                return event;
            }
        }
    }

    fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    /// `GET path` with the usual Host header.
    fn get(&self, path: &str) -> Answer {
        // HTTP/1.0: the whole body, never chunked.
        self.raw(format!("GET {path} HTTP/1.0\r\nHost: {}\r\n\r\n", self.addr).as_bytes())
    }

    /// Sends `request` as it is and reads the whole answer.
    fn raw(&self, request: &[u8]) -> Answer {
        let mut stream = TcpStream::connect(self.addr).unwrap();
        stream.set_read_timeout(Some(PATIENCE)).unwrap();
        // A server that answers before reading everything may reset the rest; the answer counts.
        let _ = stream.write_all(request);
        let mut bytes = Vec::new();
        let _ = stream.read_to_end(&mut bytes);
        Answer::parse(&bytes)
    }
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[derive(Debug)]
struct Answer {
    status: u16,
    head: String,
    body: Vec<u8>,
}

impl Answer {
    fn parse(bytes: &[u8]) -> Answer {
        let split = bytes.windows(4).position(|w| w == b"\r\n\r\n").unwrap_or_else(|| panic!("no HTTP head in {:?}", String::from_utf8_lossy(bytes)));
        let head = String::from_utf8_lossy(&bytes[..split]).into_owned();
        let status = head.split(' ').nth(1).and_then(|s| s.parse().ok()).unwrap_or_else(|| panic!("no status in {head:?}"));
        Answer { status, head, body: bytes[split + 4..].to_vec() }
    }

    fn header(&self, name: &str) -> Option<&str> {
        self.head.lines().find_map(|line| line.split_once(':').filter(|(field, _)| field.eq_ignore_ascii_case(name)).map(|(_, value)| value.trim()))
    }
}

/// Writes as editors that save atomically do: a hidden temp file, then a rename over the target.
fn save_atomic(path: &Path, bytes: &[u8]) {
    let temp = path.with_file_name(format!(".{}.saving", path.file_name().unwrap().to_string_lossy()));
    std::fs::write(&temp, bytes).unwrap();
    std::fs::rename(&temp, path).unwrap();
}

/// The example level and its side-car, copied into `dir`.
fn copy_example(dir: &Path) -> std::path::PathBuf {
    let examples = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples");
    for name in ["two_rooms.glb", "two_rooms.lpnn.toml"] {
        std::fs::copy(examples.join(name), dir.join(name)).unwrap();
    }
    dir.join("two_rooms.glb")
}
