//! The server's refusals, end to end: traversal (plain, encoded, through links, a probe file's
//! evaluation points linked out of the folder), hidden and
//! unknown paths, other methods, bodies, oversized and malformed requests, foreign host names,
//! and a non-loopback address without the flag. Each must be a 4xx, and the server must still
//! answer afterwards.

use super::*;

#[test]
fn serves_the_folders_scenes_and_refuses_everything_else() {
    let dir = tempfile::tempdir().unwrap();
    let levels = dir.path().join("levels");
    let outside = dir.path().join("outside");
    std::fs::create_dir_all(&levels).unwrap();
    std::fs::create_dir_all(&outside).unwrap();
    let scene = copy_example(&levels);
    std::fs::write(levels.join("notes.txt"), b"private").unwrap();
    std::fs::write(levels.join("two_rooms.accuracy.svg"), b"<svg/>").unwrap();
    std::fs::write(outside.join("secret.glb"), b"secret").unwrap();
    std::fs::write(dir.path().join("secret.txt"), b"secret").unwrap();
    std::os::unix::fs::symlink(outside.join("secret.glb"), levels.join("link.glb")).unwrap();
    std::os::unix::fs::symlink(&outside, levels.join("linked")).unwrap();
    std::os::unix::fs::symlink(dir.path().join("secret.txt"), levels.join("two_rooms.pareto.svg")).unwrap();
    std::os::unix::fs::symlink(dir.path().join("secret.txt"), levels.join("two_rooms.eval.json")).unwrap();
    // `all` keeps the daemon's first placement short; the refusals do not depend on it.
    let served = Served::start(&["--watch", levels.to_str().unwrap(), "--events", "json", "--method", "all", "--threads", "2"]);

    let page = served.get("/");
    assert_eq!(page.status, 200);
    assert!(String::from_utf8_lossy(&page.body).contains("/assets/view.js"));
    assert_eq!(page.header("Access-Control-Allow-Origin"), None, "no CORS: other sites' scripts cannot read the view");
    let glb = served.get("/files/two_rooms.glb");
    assert_eq!((glb.status, glb.body == std::fs::read(&scene).unwrap()), (200, true));
    assert_eq!(glb.header("Content-Type"), Some("model/gltf-binary"));
    let list: Value = serde_json::from_slice(&served.get("/api/scenes").body).unwrap();
    let names: Vec<&str> = list["scenes"].as_array().unwrap().iter().map(|s| s["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["two_rooms.glb"], "the link out of the folder is not listed");
    assert_eq!(list["scenes"][0]["plots"], serde_json::json!(["accuracy"]));
    assert_eq!(list["scenes"][0]["eval"], Value::Null, "evaluation points linked out of the folder are not offered");
    let plot = served.get("/plots/accuracy/two_rooms.glb");
    assert_eq!((plot.status, plot.header("Content-Type"), plot.body.as_slice()), (200, Some("image/svg+xml"), &b"<svg/>"[..]));

    for (path, status) in [
        ("/files/../secret.txt", 400),
        ("/files/%2e%2e/secret.txt", 400),
        ("/files/%2E%2E%2Fsecret.txt", 400),
        ("/files/linked/%2e%2e/%2e%2e/secret.txt", 400),
        ("/files//etc/passwd", 400),
        ("/files/%2Fetc%2Fpasswd", 400),
        ("/files/.lpnn/daemon.lock", 400),
        ("/files/link.glb", 404),
        ("/files/linked/secret.glb", 404),
        ("/files/notes.txt", 404),
        ("/files/two_rooms.lpnn.toml", 404),
        ("/files/", 404),
        ("/probes/notes.txt", 404),
        ("/probes/link.glb", 404),
        ("/plots/pareto/two_rooms.glb", 404),
        ("/plots/notes/two_rooms.glb", 404),
        ("/plots/accuracy/../two_rooms.glb", 400),
        ("/eval/two_rooms.glb", 404),
        ("/eval/link.glb", 404),
        ("/eval/%2e%2e/secret.txt", 400),
        ("/nothing/here", 404),
        ("/assets/missing.js", 404),
    ] {
        assert_eq!(served.get(path).status, status, "GET {path}");
    }

    // Closed after the answer: a kept-alive connection would leave the read below waiting.
    let host = format!("Host: {}\r\nConnection: close\r\n", served.addr);
    let long_target = format!("GET /files/{} HTTP/1.1\r\n{host}\r\n", "a".repeat(3000));
    let big_head = format!("GET / HTTP/1.1\r\n{host}X-Filler: {}\r\n\r\n", "b".repeat(20_000));
    for (request, status) in [
        (format!("POST / HTTP/1.1\r\n{host}Content-Length: 4\r\n\r\nabcd"), 405),
        (format!("DELETE /files/two_rooms.glb HTTP/1.1\r\n{host}\r\n"), 405),
        (format!("GET / HTTP/1.1\r\n{host}Content-Length: 10\r\n\r\n0123456789"), 413),
        (long_target, 414),
        (big_head, 431),
        ("GET / HTTP/1.1\r\nHost: evil.example:7878\r\nConnection: close\r\n\r\n".to_string(), 403),
        ("GET / HTTP/1.1\r\nConnection: close\r\n\r\n".to_string(), 403),
        ("GARBAGE\r\n\r\n".to_string(), 400),
    ] {
        let answer = served.raw(request.as_bytes());
        assert_eq!(answer.status, status, "{:?}", &request[..request.len().min(60)]);
    }
    // Cut off mid-request, and bytes that are not HTTP at all: nothing to answer, nothing to crash.
    for junk in [&b"GET /files/two_ro"[..], &[0xff, 0x00, 0x13, 0x37, b'\r', b'\n']] {
        let mut stream = TcpStream::connect(served.addr).unwrap();
        let _ = stream.write_all(junk);
    }
    assert_eq!(served.get("/api/scenes").status, 200, "still serving after all of that");
    let mut child = served;
    assert!(child.child.try_wait().unwrap().is_none(), "the daemon is still running");
}

#[test]
fn events_stream_to_the_page_as_the_daemon_prints_them() {
    let dir = tempfile::tempdir().unwrap();
    let scene = copy_example(dir.path());
    let served = Served::start(&["--watch", dir.path().to_str().unwrap(), "--events", "json", "--method", "all", "--threads", "2", "--debounce-ms", "50"]);
    // Everything printed, to compare with what is streamed (which may start a little earlier
    // than the connection suggests: the view's queue is read on a thread of its own).
    let mut printed = Vec::new();
    served.wait("first placed", |e| {
        printed.push(e.clone());
        e["event"] == "placed"
    });
    let mut stream = TcpStream::connect(served.addr).unwrap();
    stream.set_read_timeout(Some(PATIENCE)).unwrap();
    write!(stream, "GET /api/events HTTP/1.1\r\nHost: {}\r\n\r\n", served.addr).unwrap();
    let mut lines = BufReader::new(stream).lines().map_while(Result::ok);
    assert!(lines.next().unwrap().starts_with("HTTP/1.1 200"));
    assert!(lines.by_ref().take_while(|l| !l.is_empty()).any(|l| l.eq_ignore_ascii_case("Content-Type: text/event-stream")));
    // A new scene, so its events are told apart from any the first scene's files still cause.
    let added = dir.path().canonicalize().unwrap().join("copy.glb");
    save_atomic(&added, &std::fs::read(&scene).unwrap());
    let name = added.display().to_string();
    let placed = served.wait("placed of the new scene", |e| {
        printed.push(e.clone());
        e["event"] == "placed" && e["scene"] == name.as_str()
    });
    let mut streamed = Vec::new();
    for line in lines {
        let Some(json) = line.strip_prefix("data: ") else { continue };
        let event: Value = serde_json::from_str(json).unwrap();
        let done = event == placed;
        streamed.push(event);
        if done {
            break;
        }
    }
    let kinds: Vec<&str> = streamed.iter().filter(|e| e["scene"] == name.as_str()).map(|e| e["event"].as_str().unwrap()).collect();
    assert_eq!(kinds, ["queued", "started", "placed"]);
    for event in &streamed {
        assert!(printed.contains(event), "streamed but not printed as it is: {event}");
    }
    let probes = serde_json::from_slice::<Value>(&served.get("/probes/copy.glb").body).unwrap()["probes"].as_array().unwrap().len();
    assert_eq!(placed["probes"], probes, "the probe file served is the one just written");

    // The ELPs the placement rejected, found again with the file's settings: as many as it counts.
    let inside: Value = serde_json::from_slice(&served.get("/api/inside/copy.glb").body).unwrap();
    let file: Value = serde_json::from_slice(&served.get("/probes/copy.glb").body).unwrap();
    assert_eq!(inside["positions"].as_array().unwrap().len() as u64, file["elps"]["inside_geometry"].as_u64().unwrap());
    assert_eq!(served.get("/api/inside/notes.txt").status, 404);
    assert_eq!(served.get("/api/inside/%2e%2e/copy.glb").status, 400);

    // The scene list follows the events: placed with the figures of its placement, and an error
    // with its message.
    std::fs::write(dir.path().join("broken.glb"), b"not a glb").unwrap();
    let error = served.wait("error of the broken scene", |e| e["event"] == "error");
    // The view reads its events on a thread of its own: it may be a moment behind stdout.
    let status = |name: &str| {
        let list: Value = serde_json::from_slice(&served.get("/api/scenes").body).unwrap();
        list["scenes"].as_array().unwrap().iter().find(|s| s["name"] == name).unwrap()["status"].clone()
    };
    let deadline = Instant::now() + PATIENCE;
    while status("broken.glb")["state"] != "error" && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!((status("broken.glb")["state"].clone(), status("broken.glb")["error"].clone()), ("error".into(), error["error"].clone()));
    assert_eq!((status("copy.glb")["state"].clone(), status("copy.glb")["placed"].clone()), ("placed".into(), placed));
}

#[test]
fn view_serves_its_one_scene_with_the_probe_file_it_was_given() {
    let dir = tempfile::tempdir().unwrap();
    let scene = copy_example(dir.path());
    std::fs::copy(&scene, dir.path().join("other.glb")).unwrap();
    let elsewhere = tempfile::tempdir().unwrap();
    let probes = elsewhere.path().join("mine.json");
    std::fs::write(&probes, br#"{"probes": []}"#).unwrap();
    let served = Served::start(&["view", scene.to_str().unwrap(), "--probes", probes.to_str().unwrap()]);
    let list: Value = serde_json::from_slice(&served.get("/api/scenes").body).unwrap();
    assert_eq!(list["mode"], "view");
    assert_eq!(list["scenes"].as_array().unwrap().iter().map(|s| s["name"].as_str().unwrap()).collect::<Vec<_>>(), ["two_rooms.glb"]);
    assert_eq!(served.get("/probes/two_rooms.glb").body, std::fs::read(&probes).unwrap());
    assert_eq!(served.get("/files/two_rooms.glb").status, 200);
    assert_eq!(served.get("/files/other.glb").status, 404, "only the scene viewed");
    assert_eq!(served.get("/probes/other.glb").status, 404);
}

#[test]
fn another_address_only_with_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let scene = copy_example(dir.path());
    let refused = Command::new(LPNND).args(["view", scene.to_str().unwrap(), "--serve", "0.0.0.0:0"]).output().unwrap();
    let message = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{message}");
    assert!(message.contains("not a loopback address") && message.contains("--serve-public"), "{message}");
    let refused = Command::new(LPNND).args(["--watch", dir.path().to_str().unwrap(), "--serve", "[::]:0"]).output().unwrap();
    assert_eq!(refused.status.code(), Some(2), "{}", String::from_utf8_lossy(&refused.stderr));
}
