//! Which files the live view may serve, and how a request path names one.
//!
//! The rule is an allow list, not a deny list: a request names a path relative to the served
//! folder, and it is served only if it is a scene under the folder (or the one scene of `lpnnd
//! view`), a buffer or image such a scene references, a scene's probe file, or its report plots. A path is refused
//! before the file system sees it when, once percent-decoded, it is absolute or has an empty,
//! `.`, `..` or hidden (`.lpnn`, `.git`) component, a backslash or a NUL; and after, when the real
//! file (links resolved) is outside the folder.

use std::path::{Component, Path, PathBuf};

/// Why a request for a file is refused; each maps to one HTTP status.
#[derive(Debug, PartialEq, Eq)]
pub enum Refusal {
    /// The path is not one the view would ever serve (traversal, hidden, malformed): 400.
    BadPath(&'static str),
    /// Well-formed, but not a file the view serves: 404 (the same answer whether or not the file
    /// exists, so the view tells nothing about the rest of the disk).
    NotServed,
}

/// A request path, percent-decoded and checked, relative to the served folder.
pub fn relative_path(encoded: &str) -> Result<PathBuf, Refusal> {
    let decoded = crate::scene::gltf::percent_decode(encoded);
    if decoded.is_empty() {
        return Err(Refusal::NotServed);
    }
    if decoded.starts_with('/') {
        return Err(Refusal::BadPath("absolute path"));
    }
    if decoded.contains('\\') || decoded.contains('\0') {
        return Err(Refusal::BadPath("backslash or NUL in the path"));
    }
    for part in decoded.split('/') {
        match part {
            "" | "." => return Err(Refusal::BadPath("empty or '.' path component")),
            ".." => return Err(Refusal::BadPath("'..' in the path")),
            _ if part.starts_with('.') => return Err(Refusal::BadPath("hidden file or folder")),
            _ => {}
        }
    }
    let path = PathBuf::from(decoded);
    // The checks above leave only plain names; this holds on every platform's path syntax.
    debug_assert!(path.components().all(|c| matches!(c, Component::Normal(_))));
    Ok(path)
}

/// The plots of `lpnnd report accuracy` the view shows beside a scene.
pub const PLOT_KINDS: [&str; 2] = ["accuracy", "pareto"];

/// What the view serves: the scenes under a watched folder, or one scene with its probe file.
#[derive(Clone, Debug)]
pub enum Scope {
    Folder { root: PathBuf },
    Scene { root: PathBuf, scene: PathBuf, probes: PathBuf },
}

impl Scope {
    /// The scenes under a folder (`--watch DIR --serve`).
    pub fn folder(dir: &Path) -> std::io::Result<Scope> {
        Ok(Scope::Folder { root: dir.canonicalize()? })
    }

    /// One scene and its probe file (`lpnnd view`); the probe file may live anywhere.
    pub fn scene(scene: &Path, probes: Option<&Path>) -> std::io::Result<Scope> {
        let scene = std::path::absolute(scene)?;
        let root = scene.parent().unwrap_or(Path::new("/")).canonicalize()?;
        let scene = root.join(scene.file_name().unwrap_or_default());
        let probes = match probes {
            Some(p) => std::path::absolute(p)?,
            None => crate::output::default_path(&scene),
        };
        Ok(Scope::Scene { root, scene, probes })
    }

    pub fn root(&self) -> &Path {
        match self {
            Scope::Folder { root } | Scope::Scene { root, .. } => root,
        }
    }

    /// The scenes served, as absolute paths (as the daemon's events name them): for a folder,
    /// those the daemon places, less the links to files outside it.
    pub fn scenes(&self) -> Vec<PathBuf> {
        match self {
            Scope::Folder { root } => crate::daemon::scenes_under(root).into_iter().filter(|scene| scene.canonicalize().is_ok_and(|real| real.starts_with(root))).collect(),
            Scope::Scene { scene, .. } => vec![scene.clone()],
        }
    }

    /// The probe file of a served scene.
    pub fn probe_file(&self, scene: &Path) -> PathBuf {
        match self {
            Scope::Scene { probes, .. } => probes.clone(),
            Scope::Folder { .. } => crate::output::default_path(scene),
        }
    }

    /// The evaluation points `lpnnd eval` wrote beside a served scene's probe file, if it did.
    pub fn eval_file(&self, scene: &Path) -> Option<PathBuf> {
        let path = crate::output::eval_points_path(&self.probe_file(scene));
        match self {
            // Beside the probe file it was given, wherever that is.
            Scope::Scene { .. } => path.is_file().then_some(path),
            // In the folder, its real path too (a link out of it is not served).
            Scope::Folder { .. } => self.inside(&path).ok(),
        }
    }

    /// The report plot `<stem>.<kind>.svg` beside a served scene (`lpnnd report accuracy` writes
    /// them there unless given `--out`).
    pub fn plot_file(&self, scene: &Path, kind: &str) -> Option<PathBuf> {
        let name = format!("{}.{kind}.svg", scene.file_stem()?.to_str()?);
        PLOT_KINDS.contains(&kind).then(|| scene.with_file_name(name)).and_then(|plot| self.inside(&plot).ok())
    }

    /// The served scene at `relative` (a checked request path), if it is one.
    pub fn scene_at(&self, relative: &Path) -> Result<PathBuf, Refusal> {
        let path = self.root().join(relative);
        let real = self.inside(&path)?;
        match self {
            Scope::Scene { scene, .. } if &path == scene => Ok(real),
            Scope::Folder { .. } if crate::daemon::is_scene(&path) => Ok(real),
            _ => Err(Refusal::NotServed),
        }
    }

    /// The file at `relative` if the view serves it: a served scene, or a buffer or image that a
    /// served scene in its folder or one above it references.
    pub fn file_at(&self, relative: &Path) -> Result<PathBuf, Refusal> {
        if let Ok(scene) = self.scene_at(relative) {
            return Ok(scene);
        }
        let path = self.root().join(relative);
        let real = self.inside(&path)?;
        let served = self.scenes();
        let referenced = path.ancestors().skip(1).take_while(|folder| folder.starts_with(self.root())).any(|folder| {
            served.iter().filter(|scene| scene.parent() == Some(folder)).any(|scene| {
                crate::scene::gltf::referenced_files(scene).iter().any(|file| file.canonicalize().is_ok_and(|f| f == real))
            })
        });
        if referenced {
            Ok(real)
        } else {
            Err(Refusal::NotServed)
        }
    }

    /// The real path of `path` (links resolved) if it is a file inside the root.
    fn inside(&self, path: &Path) -> Result<PathBuf, Refusal> {
        let real = path.canonicalize().map_err(|_| Refusal::NotServed)?;
        if real.starts_with(self.root()) && real.is_file() {
            Ok(real)
        } else {
            Err(Refusal::NotServed)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn traversal_and_hidden_paths_are_refused_before_the_disk_is_read() {
        for (path, why) in [
            ("../secret", "'..' in the path"),
            ("a/../../secret", "'..' in the path"),
            ("%2e%2e/secret", "'..' in the path"),
            ("%2E%2E%2Fsecret", "'..' in the path"),
            ("a%2f..%2f..%2fsecret", "'..' in the path"),
            ("/etc/passwd", "absolute path"),
            ("%2Fetc%2Fpasswd", "absolute path"),
            ("..%5csecret", "backslash or NUL in the path"),
            ("a%00.glb", "backslash or NUL in the path"),
            ("a//b.glb", "empty or '.' path component"),
            ("./a.glb", "empty or '.' path component"),
            (".lpnn/cache.redb", "hidden file or folder"),
            ("levels/.git/config", "hidden file or folder"),
        ] {
            assert_eq!(relative_path(path), Err(Refusal::BadPath(why)), "{path}");
        }
        assert_eq!(relative_path(""), Err(Refusal::NotServed));
    }

    #[test]
    fn plain_and_escaped_names_are_decoded() {
        assert_eq!(relative_path("levels/two%20rooms.glb"), Ok(PathBuf::from("levels/two rooms.glb")));
        // Decoded once: a double-encoded `..` is a file literally named `%2e%2e`.
        assert_eq!(relative_path("%252e%252e/x"), Ok(PathBuf::from("%2e%2e/x")));
    }

    #[test]
    fn only_scenes_and_what_they_reference_are_served() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("levels");
        std::fs::create_dir_all(root.join("textures")).unwrap();
        let gltf = r#"{"asset":{"version":"2.0"},"buffers":[{"uri":"room.bin","byteLength":4}],"images":[{"uri":"textures/wall%20a.png"}]}"#;
        std::fs::write(root.join("room.gltf"), gltf).unwrap();
        std::fs::write(root.join("room.bin"), [0u8; 4]).unwrap();
        std::fs::write(root.join("textures/wall a.png"), b"png").unwrap();
        std::fs::write(root.join("notes.txt"), b"private").unwrap();
        std::fs::write(dir.path().join("outside.glb"), b"glb").unwrap();
        std::os::unix::fs::symlink(dir.path().join("outside.glb"), root.join("link.glb")).unwrap();
        let scope = Scope::folder(&root).unwrap();
        let real = scope.root().to_path_buf();
        let file = |p: &str| scope.file_at(Path::new(p));
        assert_eq!(file("room.gltf"), Ok(real.join("room.gltf")));
        assert_eq!(file("room.bin"), Ok(real.join("room.bin")));
        assert_eq!(file("textures/wall a.png"), Ok(real.join("textures/wall a.png")));
        assert_eq!(file("notes.txt"), Err(Refusal::NotServed));
        assert_eq!(file("link.glb"), Err(Refusal::NotServed), "a link out of the folder");
        assert_eq!(file("missing.glb"), Err(Refusal::NotServed));
        assert_eq!(file("textures"), Err(Refusal::NotServed), "a folder");

        let one = Scope::scene(&root.join("room.gltf"), None).unwrap();
        std::fs::write(root.join("other.glb"), b"glb").unwrap();
        assert_eq!(one.file_at(Path::new("room.bin")), Ok(real.join("room.bin")));
        assert_eq!(one.file_at(Path::new("other.glb")), Err(Refusal::NotServed), "view serves its one scene");
    }
}
