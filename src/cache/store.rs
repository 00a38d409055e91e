//! The on-disk store: a redb database (the only redb user) with four tables.
//!
//! - `meta` (`&str → &str`): `"schema"` → [`schema_tag`], the cache schema and the lpnnd version
//!   that wrote it. Any other value, or a file redb cannot open, is rebuilt with a warning.
//! - `heads` (`[u8; 28] → &[u8]`): key = the scene key (16 bytes, blake3 of the scene's
//!   canonical path) then the cell's coordinates x, y, z (big-endian i32 with the sign bit
//!   flipped, so one scene's cells are one contiguous range); value: a [`Head`], the cell's
//!   results and what they were computed from (small, rewritten whenever they change).
//! - `tapes` (`[u8; 32] → &[u8]`): key = a cell's key then the ELP's place in the cell's
//!   canonical order (big-endian u32); value: the ELP's tape, every ray query its bake asked
//!   with the answer (large; one per ELP, so an edit rewrites the tapes of the ELPs whose
//!   answers changed, not of every ELP beside them in the cell).
//! - `tables` (`[u8; 32] → &[u8]`): scene key then a table id → the scene's triangles as they
//!   were when a tape was written or proven valid ([`Table`]); kept while a head names it.
//!
//! Every value proves its integrity: a head ends with 16 bytes of blake3 of what precedes it,
//! an ELP's tape hashes to the tape id its head names for that ELP, a table's to its id. A value that fails
//! is a miss (traced again), never used. A head, little-endian throughout:
//!
//! ```text
//! tape table, valid table   2 × 16 B
//! tape digest, shade digest          2 × 32 B   (see cache/mod.rs)
//! elps lo, hi   6 × i32  the lattice range of the cell's ELPs
//! flags         u8     bit 0: a path left the level
//! shading box   6 × f32  bounds of the points where lights were evaluated (local frame)
//! queries       u64    ray queries of the cell (what a bake without a cache casts)
//! triangles     varint n, n × varint: the slots the tape's answers name, each `0` (an empty
//!               slot: its triangle left, kept so the others keep their places) or `zigzag(gap
//!               to the previous slot's index) + 1`, indices into its tape table
//! lights        varint n, n × (u8 directional, 3 × f32, f32 range): what the tape's shadow rays
//!               aimed at, and the farthest range (∞: none) each light had while they were cast
//! per ELP       u8 valid; if valid: f32 occlusion, f32 normal variance, 27 × f32 SH
//!               (coefficient-major); 16 B its tape's id (blake3 of its tape's bytes); 16 B
//!               digest of its shading's other inputs; u8 flags
//!               (bit 0: a path escaped, bit 1: every segment was bounded); 6 × f32 the box of
//!               its shading points; if bit 1, 6 × f32 the box of its segments; its work:
//!               6 varints (validity, primary, bounce rays, spot-cone tests, emission, sky
//!               terms), varint n, n × (varint light index, varint shadow rays)
//! checksum      16 B
//! ```
//!
//! An ELP's tape: `varint n` validity answers, `varint n` normal answers, `varint n` direct shadows, `varint n` paths each `varint n` vertices, a vertex an
//! answer then `varint n` shadows. An answer is `varint 0` (a miss) or `varint (triangle << 1 |
//! 1)`, the triangle its slot in the head's triangle list (where on it, and how far, follow
//! from the ray); a shadow is `varint (light << 1 | blocked)`.
//!
//! Crash safety is redb's: a commit is durable and atomic, so `kill -9` leaves the last
//! committed state. One process at a time: redb locks the file, and a second opener is told.

use super::geometry::Table;
use super::memo::{Answer, LightKey, Shadow, Tape, Vertex};
use crate::grid::Elp;
use crate::sh::Sh9Rgb;
use crate::transport::{ElpLight, Work};
use glam::{IVec3, Vec3};
use redb::{Database, DatabaseError, ReadableDatabase, ReadableTable, TableDefinition};
use std::path::{Path, PathBuf};

/// Bump when the record layout or anything transport computes changes meaning.
pub const SCHEMA: u32 = 9;

/// A slot of a head's triangle list that names no triangle: one a tape named left the scene,
/// and the slot stays so that the other slots, which the kept ELPs' tapes name, stay in place.
pub const EMPTY_SLOT: u32 = u32::MAX - 1;

const HEADS: TableDefinition<[u8; 28], &[u8]> = TableDefinition::new("heads");
const TAPES: TableDefinition<[u8; 32], &[u8]> = TableDefinition::new("tapes");
const TABLES: TableDefinition<[u8; 32], &[u8]> = TableDefinition::new("tables");
const META: TableDefinition<&str, &str> = TableDefinition::new("meta");
/// What `meta.schema` holds for stores this build can read.
pub fn schema_tag() -> String {
    format!("lpnn-cache {SCHEMA}, lpnnd {}", env!("CARGO_PKG_VERSION"))
}

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{path}: the cache is in use by another lpnnd (one daemon per cache); stop it, or give this one another --cache")]
    Locked { path: String },
    #[error("{path}: cannot open the cache: {why}")]
    Open { path: String, why: String },
    /// An operation failed; the store was reopened or rebuilt (or is unavailable) for the next.
    #[error("{path}: {why}")]
    Failed { path: String, why: String },
}

/// An open cache file. Every operation is guarded: an I/O error reopens the file, a damaged one
/// (an error redb calls corruption, or a panic inside redb) is replaced by an empty store, and
/// where neither works the store stays unavailable and every call fails (the cache is derived
/// data: a placement without it is only slower).
pub struct Store {
    db: std::sync::RwLock<Option<Database>>,
    path: PathBuf,
    /// The file's size after the last compaction (or at open).
    compacted_bytes: std::sync::atomic::AtomicU64,
    /// Why the file found there was replaced by an empty one, if it was.
    pub rebuilt: Option<String>,
}

/// Identifies a scene's records: blake3 of its canonical path.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct SceneKey([u8; 16]);

impl SceneKey {
    pub fn of(scene: &Path) -> SceneKey {
        let path = scene.canonicalize().unwrap_or_else(|_| scene.to_path_buf());
        let hash = blake3::hash(path.to_string_lossy().as_bytes());
        SceneKey(hash.as_bytes()[..16].try_into().expect("16 of 32 bytes"))
    }

    fn table_key(&self, id: [u8; 16]) -> [u8; 32] {
        let mut key = [0u8; 32];
        key[..16].copy_from_slice(&self.0);
        key[16..].copy_from_slice(&id);
        key
    }

    fn key(&self, cell: IVec3) -> [u8; 28] {
        let mut key = [0u8; 28];
        key[..16].copy_from_slice(&self.0);
        for (axis, c) in cell.to_array().into_iter().enumerate() {
            key[16 + 4 * axis..20 + 4 * axis].copy_from_slice(&((c as u32) ^ 0x8000_0000).to_be_bytes());
        }
        key
    }

    /// The key of ELP `k` of `cell`'s tape; `k = u32::MAX` ends the cell's range.
    fn tape_key(&self, cell: IVec3, k: u32) -> [u8; 32] {
        let mut key = [0u8; 32];
        key[..28].copy_from_slice(&self.key(cell));
        key[28..].copy_from_slice(&k.to_be_bytes());
        key
    }

    fn cell(key: &[u8; 28]) -> IVec3 {
        let c = |axis: usize| (u32::from_be_bytes(key[16 + 4 * axis..20 + 4 * axis].try_into().expect("4 bytes")) ^ 0x8000_0000) as i32;
        IVec3::new(c(0), c(1), c(2))
    }
}

enum OpenFailure {
    Locked,
    /// The file is there and can be read and written, but is not a store this build reads.
    Unusable(String),
    /// The file cannot be opened for reading and writing (permissions, a read-only or full disk).
    Io(String),
}

impl Store {
    /// Opens (or creates) the store at `path`. A file proven damaged or foreign (readable and
    /// writable, but not a store this build reads) is replaced by an empty one, with a warning;
    /// any other failure is an error, and the file is left alone.
    pub fn open(path: &Path) -> Result<Store, StoreError> {
        let fail = |why: String| StoreError::Open { path: path.display().to_string(), why };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| fail(format!("cannot create {}: {e}", dir.display())))?;
        }
        let opened = |f: OpenFailure| match f {
            OpenFailure::Locked => StoreError::Locked { path: path.display().to_string() },
            OpenFailure::Unusable(why) | OpenFailure::Io(why) => fail(why),
        };
        match try_open(path) {
            Ok(db) => Ok(Store::new(db, path, None)),
            Err(OpenFailure::Unusable(why)) => {
                tracing::warn!("{}: {why}; rebuilding the cache from scratch", path.display());
                std::fs::remove_file(path).map_err(|e| fail(format!("{why}, and cannot remove it: {e}")))?;
                let db = try_open(path).map_err(opened)?;
                Ok(Store::new(db, path, Some(why)))
            }
            Err(f) => Err(opened(f)),
        }
    }

    fn new(db: Database, path: &Path, rebuilt: Option<String>) -> Store {
        let size = std::fs::metadata(path).map_or(0, |m| m.len());
        Store { db: std::sync::RwLock::new(Some(db)), path: path.to_path_buf(), compacted_bytes: size.into(), rebuilt }
    }

    /// Runs `op` on the database; on failure, recovers for the next call (see [`Store`]).
    fn guarded<T>(&self, op: impl FnOnce(&Database) -> Result<T, redb::Error>) -> Result<T, StoreError> {
        let failed = |why: String| StoreError::Failed { path: self.path.display().to_string(), why };
        let outcome = {
            let db = self.db.read().unwrap_or_else(|p| p.into_inner());
            let Some(db) = db.as_ref() else { return Err(failed("the cache is unavailable".into())) };
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| op(db)))
        };
        let (why, damaged) = match outcome {
            Ok(Ok(value)) => return Ok(value),
            Ok(Err(e)) => {
                let damaged = matches!(&e, redb::Error::Corrupted(_));
                (e.to_string(), damaged)
            }
            Err(_) => ("the cache's database failed (redb panicked on damaged data)".to_string(), true),
        };
        Err(failed(self.recover(why, damaged)))
    }

    /// After a failed operation: reopens the file, or, if it is damaged, replaces it by an empty
    /// store. Returns what happened, for the caller's warning.
    fn recover(&self, why: String, damaged: bool) -> String {
        let mut db = self.db.write().unwrap_or_else(|p| p.into_inner());
        // Closed first: redb holds a lock on the file while open.
        *db = None;
        if damaged {
            if let Err(e) = std::fs::remove_file(&self.path) {
                return format!("{why}; cannot remove the damaged file ({e}): running without the cache");
            }
        }
        match try_open(&self.path) {
            Ok(fresh) => {
                *db = Some(fresh);
                format!("{why}; {}", if damaged { "rebuilt the cache from scratch" } else { "reopened the cache" })
            }
            Err(OpenFailure::Locked) => format!("{why}; another lpnnd took the cache: running without it"),
            Err(OpenFailure::Unusable(more) | OpenFailure::Io(more)) => format!("{why}; cannot reopen the cache ({more}): running without it"),
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Every stored head of `scene`, by cell (undecoded).
    pub fn heads(&self, scene: SceneKey) -> Result<Vec<(IVec3, Vec<u8>)>, StoreError> {
        self.guarded(|db| {
            let txn = db.begin_read()?;
            let table = txn.open_table(HEADS)?;
            let mut out = Vec::new();
            for entry in table.range(scene.key(IVec3::MIN)..=scene.key(IVec3::MAX))? {
                let (key, value) = entry?;
                out.push((SceneKey::cell(&key.value()), value.value().to_vec()));
            }
            Ok(out)
        })
    }

    /// The ELPs' tapes of each of `cells` of `scene` (undecoded), by their place in the cell.
    pub fn tapes(&self, scene: SceneKey, cells: &[IVec3]) -> Result<Vec<ElpTapes>, StoreError> {
        self.guarded(|db| {
            let txn = db.begin_read()?;
            let table = txn.open_table(TAPES)?;
            let mut out = Vec::with_capacity(cells.len());
            for &c in cells {
                let mut tapes = ElpTapes::new();
                for entry in table.range(scene.tape_key(c, 0)..=scene.tape_key(c, u32::MAX))? {
                    let (key, value) = entry?;
                    let k = u32::from_be_bytes(key.value()[28..].try_into().expect("4 bytes")) as usize;
                    if k >= tapes.len() {
                        tapes.resize(k + 1, None);
                    }
                    tapes[k] = Some(value.value().to_vec());
                }
                out.push(tapes);
            }
            Ok(out)
        })
    }

    /// Triangle table `id` of `scene`, if stored and whole.
    pub fn table(&self, scene: SceneKey, id: [u8; 16]) -> Result<Option<Table>, StoreError> {
        self.guarded(|db| {
            let txn = db.begin_read()?;
            let table = txn.open_table(TABLES)?;
            let found = table.get(scene.table_key(id))?.and_then(|v| Table::decode(id, v.value()));
            Ok(found)
        })
    }

    /// In one durable transaction, for `scene`: stores `heads` and `tapes`, deletes the cells
    /// `removes`, stores `table` unless it is there, and keeps only the tables in `keep_tables`.
    pub fn write(&self, scene: SceneKey, writes: &Writes, table: &Table, keep_tables: &[[u8; 16]]) -> Result<(), StoreError> {
        self.guarded(|db| {
            let txn = db.begin_write()?;
            {
                // Inserted in key order, not the order cells finished in: the B-trees' pages
                // fill as they split, and the daemon bench's first store came out 10 % smaller
                // (5.2 against 5.8 KB per valid ELP, compacted).
                let mut heads = txn.open_table(HEADS)?;
                let mut sorted: Vec<_> = writes.heads.iter().map(|(cell, bytes)| (scene.key(*cell), bytes)).collect();
                sorted.sort_unstable_by_key(|a| a.0);
                for (key, bytes) in sorted {
                    heads.insert(key, bytes.as_slice())?;
                }
                let mut tapes = txn.open_table(TAPES)?;
                let cell_range = |cell: IVec3| scene.tape_key(cell, 0)..=scene.tape_key(cell, u32::MAX);
                for (cell, write) in &writes.tapes {
                    if write.whole {
                        tapes.retain_in(cell_range(*cell), |_, _| false)?;
                    }
                }
                let mut sorted: Vec<_> = writes.tapes.iter().flat_map(|(cell, write)| write.elps.iter().map(|(k, bytes)| (scene.tape_key(*cell, *k), bytes))).collect();
                sorted.sort_unstable_by_key(|a| a.0);
                for (key, bytes) in sorted {
                    tapes.insert(key, bytes.as_slice())?;
                }
                for cell in &writes.removes {
                    heads.remove(scene.key(*cell))?;
                    tapes.retain_in(cell_range(*cell), |_, _| false)?;
                }
                let mut tables = txn.open_table(TABLES)?;
                if keep_tables.contains(&table.id) && tables.get(scene.table_key(table.id))?.is_none() {
                    tables.insert(scene.table_key(table.id), table.encode().as_slice())?;
                }
                let stale: Vec<[u8; 32]> = tables
                    .range(scene.table_key([0; 16])..=scene.table_key([0xff; 16]))?
                    .map(|e| e.map(|(k, _)| k.value()))
                    .collect::<Result<Vec<_>, _>>()?
                    .into_iter()
                    .filter(|k| !keep_tables.iter().any(|id| k[16..] == id[..]))
                    .collect();
                for k in stale {
                    tables.remove(k)?;
                }
            }
            txn.commit()?;
            Ok(())
        })
    }

    /// Gives the file back the pages transactions freed once it has doubled since it was last
    /// compacted (redb keeps them for reuse; a file rewritten edit after edit would settle at
    /// about three times its data), so the cost comes once per doubling, not with every edit.
    /// Best effort: a failure is only a larger file.
    pub fn compact_if_grown(&self) {
        let size = self.file_bytes();
        let last = self.compacted_bytes.load(std::sync::atomic::Ordering::Relaxed);
        if size < (2 * last).max(1 << 20) {
            return;
        }
        let mut db = self.db.write().unwrap_or_else(|p| p.into_inner());
        if let Some(db) = db.as_mut() {
            let compacted = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| db.compact(redb::CompactionMode::Balanced)));
            if !matches!(compacted, Ok(Ok(_))) {
                tracing::debug!("{}: compaction failed; the file stays as large", self.path.display());
            }
        }
        self.compacted_bytes.store(self.file_bytes(), std::sync::atomic::Ordering::Relaxed);
    }

    /// Bytes of the store file on disk.
    pub fn file_bytes(&self) -> u64 {
        std::fs::metadata(&self.path).map_or(0, |m| m.len())
    }
}

/// Opens the store at `path`, creating it if absent; a panic inside redb counts as damage.
fn try_open(path: &Path) -> Result<Database, OpenFailure> {
    // A file this process may not read and write is not damaged, whatever redb would say.
    if path.exists() {
        if let Err(e) = std::fs::OpenOptions::new().read(true).write(true).open(path) {
            return Err(OpenFailure::Io(format!("cannot open it for reading and writing: {e}")));
        }
    }
    std::panic::catch_unwind(|| open_db(path)).unwrap_or_else(|_| Err(OpenFailure::Unusable("not a readable cache (redb panicked)".into())))
}

fn open_db(path: &Path) -> Result<Database, OpenFailure> {
    let db = Database::create(path).map_err(|e| match e {
        DatabaseError::DatabaseAlreadyOpen | DatabaseError::LockProtocolMismatch => OpenFailure::Locked,
        e => OpenFailure::Unusable(format!("not a readable cache ({e})")),
    })?;
    let unusable = |e: redb::Error| OpenFailure::Unusable(format!("not a readable cache ({e})"));
    let txn = db.begin_write().map_err(|e| unusable(e.into()))?;
    {
        let mut meta = txn.open_table(META).map_err(|e| unusable(e.into()))?;
        let found = meta.get("schema").map_err(|e| unusable(e.into()))?.map(|v| v.value().to_string());
        match found {
            Some(tag) if tag == schema_tag() => {}
            Some(tag) => return Err(OpenFailure::Unusable(format!("written by {tag}, this is {}", schema_tag()))),
            None => {
                meta.insert("schema", schema_tag().as_str()).map_err(|e| unusable(e.into()))?;
            }
        }
        txn.open_table(HEADS).map_err(|e| unusable(e.into()))?;
        for table in [TAPES, TABLES] {
            txn.open_table(table).map_err(|e| unusable(e.into()))?;
        }
    }
    txn.commit().map_err(|e| unusable(e.into()))?;
    Ok(db)
}

/// What one bake writes to the store.
#[derive(Default)]
pub struct Writes {
    pub heads: Vec<(IVec3, Vec<u8>)>,
    pub tapes: Vec<(IVec3, TapeWrite)>,
    pub removes: Vec<IVec3>,
}

/// The ELP tapes of one cell to write.
#[derive(Default)]
pub struct TapeWrite {
    /// The cell's tapes are all in `elps`: any other stored for it goes.
    pub whole: bool,
    /// ELPs' places in the cell and their encoded tapes.
    pub elps: Vec<(u32, Vec<u8>)>,
}

impl TapeWrite {
    /// Bytes of its tapes.
    pub fn bytes(&self) -> usize {
        self.elps.iter().map(|(_, b)| b.len()).sum()
    }
}

/// A cell's stored ELP tapes, by place in the cell (`None`: none stored).
pub type ElpTapes = Vec<Option<Vec<u8>>>;

impl Writes {
    pub fn is_empty(&self) -> bool {
        self.heads.is_empty() && self.tapes.is_empty() && self.removes.is_empty()
    }

    pub fn bytes(&self) -> usize {
        self.heads.iter().map(|(_, b)| b.len()).chain(self.tapes.iter().map(|(_, w)| w.bytes())).sum()
    }
}

/// One cell's results and what they were computed from (the layout is in the module doc).
#[derive(Clone, Debug, PartialEq)]
pub struct Head {
    /// The table the tape's triangle indices refer to.
    pub tape_table: [u8; 16],
    /// The latest table the tape's answers were proven to hold for.
    pub valid_table: [u8; 16],
    pub tape_digest: [u8; 32],
    pub shade_digest: [u8; 32],
    /// Lattice range of the cell's ELPs (inclusive).
    pub elps_lo: IVec3,
    pub elps_hi: IVec3,
    pub escaped: bool,
    pub shading_box: (Vec3, Vec3),
    /// Ray queries of the cell (what a bake without a cache casts).
    pub queries: u64,
    /// Ascending indices into the tape table.
    pub triangles: Vec<u32>,
    pub lights: Vec<LightKey>,
    /// Per light of `lights`, the farthest range it had while the cell's tapes were written
    /// (`None`: unbounded): every shadow ray toward it on them leaves from within that.
    pub light_ranges: Vec<Option<f32>>,
    /// In canonical order over `elps_lo..=elps_hi`.
    pub elps: Vec<StoredElp>,
}

/// One ELP's stored result.
#[derive(Clone, Debug, PartialEq)]
pub struct StoredElp {
    pub light: ElpLight,
    /// `channels` left at 0 (it is the plan's).
    pub work: Work,
    /// blake3 of its encoded tape (first 16).
    pub tape: [u8; 16],
    /// Of what its shading read besides its tape (see cache/mod.rs).
    pub digest: [u8; 16],
    /// Bounds of its shading points, and whether a path escaped: where lights and sky reach it.
    pub shading_box: (Vec3, Vec3),
    pub escaped: bool,
    /// Bounds of every segment its queries looked along, if all were bounded: no changed
    /// triangle outside them can change an answer.
    pub reach: Option<(Vec3, Vec3)>,
}

impl Head {
    /// The identity of the cell's tape: of its ELPs' tape ids.
    pub fn tape_id(&self) -> [u8; 16] {
        let mut h = blake3::Hasher::new();
        self.elps.iter().for_each(|e| {
            h.update(&e.tape);
        });
        h.finalize().as_bytes()[..16].try_into().expect("16 of 32 bytes")
    }

    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(256 + 3 * self.triangles.len() + 129 * self.elps.len());
        out.extend(self.tape_table);
        out.extend(self.valid_table);
        out.extend(self.tape_digest);
        out.extend(self.shade_digest);
        for c in self.elps_lo.to_array().into_iter().chain(self.elps_hi.to_array()) {
            out.extend(c.to_le_bytes());
        }
        out.push(u8::from(self.escaped));
        for c in self.shading_box.0.to_array().into_iter().chain(self.shading_box.1.to_array()) {
            out.extend(c.to_le_bytes());
        }
        out.extend(self.queries.to_le_bytes());
        write_varint(self.triangles.len() as u32, &mut out);
        let mut previous = 0;
        for &t in &self.triangles {
            if t == EMPTY_SLOT {
                out.push(0);
            } else {
                let gap = i64::from(t) - i64::from(previous);
                write_varint64(((gap << 1) ^ (gap >> 63)) as u64 + 1, &mut out);
                previous = t;
            }
        }
        debug_assert_eq!(self.lights.len(), self.light_ranges.len(), "a range per light");
        write_varint(self.lights.len() as u32, &mut out);
        for (l, range) in self.lights.iter().zip(&self.light_ranges) {
            out.push(u8::from(l.directional));
            l.vector.to_array().iter().for_each(|c| out.extend(c.to_le_bytes()));
            out.extend(range.unwrap_or(f32::INFINITY).to_le_bytes());
        }
        for elp in &self.elps {
            let light = &elp.light;
            out.push(u8::from(light.valid));
            if light.valid {
                out.extend(light.occlusion.to_le_bytes());
                out.extend(light.normal_variance.to_le_bytes());
                for c in light.sh.to_array() {
                    out.extend(c.to_le_bytes());
                }
            }
            out.extend(elp.tape);
            out.extend(elp.digest);
            out.push(u8::from(elp.escaped) | u8::from(elp.reach.is_some()) << 1);
            for b in [Some(elp.shading_box), elp.reach].into_iter().flatten() {
                for c in b.0.to_array().into_iter().chain(b.1.to_array()) {
                    out.extend(c.to_le_bytes());
                }
            }
            let w = &elp.work;
            for n in [w.validity_rays, w.primary_rays, w.bounce_rays, w.spot_cone_tests, w.emission_terms, w.sky_terms] {
                write_varint64(n, &mut out);
            }
            let shadow: Vec<(usize, u64)> = w.shadow_rays.iter().copied().enumerate().filter(|&(_, n)| n > 0).collect();
            write_varint(shadow.len() as u32, &mut out);
            for (i, n) in shadow {
                write_varint(i as u32, &mut out);
                write_varint64(n, &mut out);
            }
        }
        let checksum = checksum(&out);
        out.extend(checksum);
        out
    }

    /// `None` for bytes that are not a whole, intact head (the cell then counts as not cached).
    pub fn decode(bytes: &[u8]) -> Option<Head> {
        let (body, sum) = bytes.split_last_chunk::<16>()?;
        if checksum(body) != *sum {
            return None;
        }
        let mut r = Reader(body);
        let (tape_table, valid_table) = (r.take::<16>()?, r.take::<16>()?);
        let (tape_digest, shade_digest) = (r.take::<32>()?, r.take::<32>()?);
        let (elps_lo, elps_hi) = (r.ivec3()?, r.ivec3()?);
        let escaped = r.u8()? & 1 != 0;
        let shading_box = (r.vec3()?, r.vec3()?);
        let queries = r.u64()?;
        let n = r.count()?;
        let mut triangles = Vec::with_capacity(n);
        let mut previous = 0u32;
        for _ in 0..n {
            match r.varint64()? {
                0 => triangles.push(EMPTY_SLOT),
                v => {
                    let zigzag = v - 1;
                    let gap = (zigzag >> 1) as i64 ^ -((zigzag & 1) as i64);
                    previous = u32::try_from(i64::from(previous) + gap).ok().filter(|&t| t < EMPTY_SLOT)?;
                    triangles.push(previous);
                }
            }
        }
        let n = r.count()?;
        let (mut lights, mut light_ranges) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for _ in 0..n {
            lights.push(LightKey { directional: r.u8()? != 0, vector: r.vec3()? });
            light_ranges.push(Some(r.f32()?).filter(|range| range.is_finite()));
        }
        let dims = elps_hi - elps_lo + IVec3::ONE;
        if dims.cmplt(IVec3::ONE).any() || dims.cmpgt(IVec3::splat(64)).any() {
            return None;
        }
        let mut elps = Vec::with_capacity((dims.x * dims.y * dims.z) as usize);
        for _ in 0..dims.x * dims.y * dims.z {
            let valid = r.u8()? != 0;
            let light = match valid {
                true => {
                    let (occlusion, normal_variance) = (r.f32()?, r.f32()?);
                    let mut sh = [0f32; 27];
                    for c in &mut sh {
                        *c = r.f32()?;
                    }
                    ElpLight { sh: Sh9Rgb::from_array(sh), valid, occlusion, normal_variance }
                }
                false => ElpLight::INSIDE_GEOMETRY,
            };
            let (tape, digest) = (r.take::<16>()?, r.take::<16>()?);
            let flags = r.u8()?;
            let escaped = flags & 1 != 0;
            let shading_box = (r.vec3()?, r.vec3()?);
            let reach = match flags & 2 != 0 {
                true => Some((r.vec3()?, r.vec3()?)),
                false => None,
            };
            let mut work = Work { validity_rays: r.varint64()?, primary_rays: r.varint64()?, bounce_rays: r.varint64()?, spot_cone_tests: r.varint64()?, emission_terms: r.varint64()?, sky_terms: r.varint64()?, ..Work::default() };
            for _ in 0..r.count()? {
                let (i, n) = (r.varint()? as usize, r.varint64()?);
                if i > u16::MAX as usize {
                    return None;
                }
                if work.shadow_rays.len() <= i {
                    work.shadow_rays.resize(i + 1, 0);
                }
                work.shadow_rays[i] = n;
            }
            elps.push(StoredElp { light, work, tape, digest, shading_box, escaped, reach });
        }
        r.0.is_empty().then_some(Head { tape_table, valid_table, tape_digest, shade_digest, elps_lo, elps_hi, escaped, shading_box, queries, triangles, lights, light_ranges, elps })
    }
}

/// 16 bytes of blake3: what every stored value is checked against.
pub fn checksum(bytes: &[u8]) -> [u8; 16] {
    blake3::hash(bytes).as_bytes()[..16].try_into().expect("16 of 32 bytes")
}

/// Encodes one ELP's tape; `slot(t)` gives a hit triangle's slot in the head's list.
pub fn encode_tape(tape: &Tape, slot: impl Fn(u32) -> u32) -> Vec<u8> {
    // About two bytes an answer and one a shadow.
    let mut out = Vec::with_capacity(8 + 2 * (tape.validity.len() + tape.normals.len() + tape.paths.len() + 2 * tape.vertices.len()) + tape.shadows.len() + tape.direct.len());
    let answer = |a: &Answer, out: &mut Vec<u8>| match a {
        None => out.push(0),
        Some(t) => write_varint(slot(*t) << 1 | 1, out),
    };
    let shadows = |s: &[Shadow], out: &mut Vec<u8>| {
        write_varint(s.len() as u32, out);
        s.iter().for_each(|s| write_varint(u32::from(s.light) << 1 | u32::from(s.blocked), out));
    };
    for answers in [&tape.validity, &tape.normals] {
        write_varint(answers.len() as u32, &mut out);
        answers.iter().for_each(|a| answer(a, &mut out));
    }
    shadows(&tape.direct, &mut out);
    write_varint(tape.paths.len() as u32, &mut out);
    for i in 0..tape.paths.len() {
        let path = tape.path(i);
        write_varint(path.len() as u32, &mut out);
        for k in path {
            answer(&tape.vertices[k].hit, &mut out);
            shadows(tape.vertex_shadows(k), &mut out);
        }
    }
    out
}

/// A stored cell's ELP tapes, each checked against its head's id when first read.
pub struct CellTape<'a> {
    elps: &'a [Option<Vec<u8>>],
    head: &'a Head,
}

impl<'a> CellTape<'a> {
    /// The tapes `elps` of the cell `head` names.
    pub fn new(elps: &'a [Option<Vec<u8>>], head: &'a Head) -> CellTape<'a> {
        CellTape { elps, head }
    }

    /// ELP `k`'s tape; `slots[p]` is the current index of the triangle in the head's slot `p`
    /// (or [`GONE`](super::geometry::GONE)). `None` unless it is whole and names only filled
    /// slots and listed lights.
    pub fn decode(&self, k: usize, slots: &[u32], n_lights: usize) -> Option<Tape> {
        let bytes = self.elps.get(k)?.as_deref().filter(|b| checksum(b) == self.head.elps[k].tape)?;
        let mut r = Reader(bytes);
        let answer = |r: &mut Reader| -> Option<Answer> {
            let tag = r.varint()?;
            match tag {
                0 => Some(None),
                _ if tag & 1 == 1 => Some(Some(*slots.get((tag >> 1) as usize).filter(|&&t| t != EMPTY_SLOT)?)),
                _ => None,
            }
        };
        let shadows = |r: &mut Reader, out: &mut Vec<Shadow>| -> Option<()> {
            for _ in 0..r.count()? {
                let s = r.varint()?;
                let light = (s >> 1) as usize;
                (light < n_lights).then_some(())?;
                out.push(Shadow { light: light as u16, blocked: s & 1 != 0 });
            }
            Some(())
        };
        // Sized for the bytes (a vertex takes at least two, a shadow one): growing the vectors
        // one push at a time was a tenth of a mesh edit's replays.
        let mut tape = Tape { vertices: Vec::with_capacity(bytes.len() / 2), shadows: Vec::with_capacity(bytes.len()), ..Tape::default() };
        for k in 0..2 {
            let answers = (0..r.count()?).map(|_| answer(&mut r)).collect::<Option<Vec<_>>>()?;
            if k == 0 { tape.validity = answers } else { tape.normals = answers }
        }
        shadows(&mut r, &mut tape.direct)?;
        let n_paths = r.count()?;
        tape.paths.reserve_exact(n_paths);
        for _ in 0..n_paths {
            tape.paths.push(tape.vertices.len() as u32);
            for _ in 0..r.count()? {
                let hit = answer(&mut r)?;
                tape.vertices.push(Vertex { hit, shadows_start: tape.shadows.len() as u32 });
                shadows(&mut r, &mut tape.shadows)?;
            }
        }
        r.0.is_empty().then_some(tape)
    }
}

/// ELPs of the lattice range `lo..=hi`, in canonical order.
pub fn lattice_ids(lo: IVec3, hi: IVec3) -> impl Iterator<Item = IVec3> {
    (lo.z..=hi.z).flat_map(move |z| (lo.y..=hi.y).flat_map(move |y| (lo.x..=hi.x).map(move |x| IVec3::new(x, y, z))))
}

/// The ELPs' positions are not stored: they follow from the lattice ids.
pub fn elps_of(lo: IVec3, hi: IVec3, grid: &crate::grid::Grid) -> Vec<Elp> {
    lattice_ids(lo, hi).filter_map(|id| grid.index(id)).map(|i| grid.elps[i]).collect()
}

fn write_varint64(mut n: u64, out: &mut Vec<u8>) {
    while n >= 0x80 {
        out.push(n as u8 | 0x80);
        n >>= 7;
    }
    out.push(n as u8);
}

fn write_varint(n: u32, out: &mut Vec<u8>) {
    write_varint64(u64::from(n), out);
}

struct Reader<'a>(&'a [u8]);

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> Option<[u8; N]> {
        let (head, rest) = self.0.split_first_chunk::<N>()?;
        self.0 = rest;
        Some(*head)
    }
    fn u8(&mut self) -> Option<u8> {
        self.take::<1>().map(|b| b[0])
    }
    fn i32(&mut self) -> Option<i32> {
        self.take().map(i32::from_le_bytes)
    }
    fn u64(&mut self) -> Option<u64> {
        self.take().map(u64::from_le_bytes)
    }
    fn f32(&mut self) -> Option<f32> {
        self.take().map(f32::from_le_bytes)
    }
    fn ivec3(&mut self) -> Option<IVec3> {
        Some(IVec3::new(self.i32()?, self.i32()?, self.i32()?))
    }
    fn vec3(&mut self) -> Option<Vec3> {
        Some(Vec3::new(self.f32()?, self.f32()?, self.f32()?))
    }
    fn varint64(&mut self) -> Option<u64> {
        // Most of a tape's varints are one byte.
        if let Some((&byte, rest)) = self.0.split_first().filter(|(&b, _)| b < 0x80) {
            self.0 = rest;
            return Some(u64::from(byte));
        }
        let mut n = 0u64;
        for shift in (0..70).step_by(7) {
            let byte = self.u8()?;
            let bits = u64::from(byte & 0x7f);
            if shift > 0 && bits.leading_zeros() < shift {
                return None;
            }
            n |= bits << shift;
            if byte & 0x80 == 0 {
                return Some(n);
            }
        }
        None
    }
    fn varint(&mut self) -> Option<u32> {
        self.varint64()?.try_into().ok()
    }
    /// A count of items of at least one byte each: never more than the bytes left.
    fn count(&mut self) -> Option<usize> {
        let n = self.varint()? as usize;
        (n <= self.0.len()).then_some(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn head() -> Head {
        let mut sh = [0f32; 27];
        sh.iter_mut().enumerate().for_each(|(i, c)| *c = i as f32 * 0.5 - 3.0);
        Head {
            tape_table: [2; 16],
            valid_table: [3; 16],
            tape_digest: [4; 32],
            shade_digest: [5; 32],
            elps_lo: IVec3::new(-4, 0, 8),
            elps_hi: IVec3::new(-3, 0, 8),
            escaped: true,
            shading_box: (Vec3::new(-1.0, 0.0, 2.0), Vec3::new(3.0, 4.5, 6.0)),
            queries: 99,
            triangles: vec![0, 3, 200, 70_000, EMPTY_SLOT, 5],
            lights: vec![LightKey { directional: true, vector: Vec3::NEG_Y }, LightKey { directional: false, vector: Vec3::new(1.0, 2.0, 3.0) }],
            light_ranges: vec![None, Some(4.5)],
            elps: vec![
                StoredElp {
                    light: ElpLight { sh: Sh9Rgb::from_array(sh), valid: true, occlusion: 0.25, normal_variance: 0.125 },
                    work: Work { validity_rays: 1, primary_rays: 2, bounce_rays: 300, shadow_rays: vec![0, 5, 0, 1 << 40], spot_cone_tests: 4, emission_terms: 6, sky_terms: 7, channels: 0 },
                    tape: [1; 16],
                    digest: [6; 16],
                    shading_box: (Vec3::splat(-1.0), Vec3::splat(2.5)),
                    escaped: true,
                    reach: None,
                },
                StoredElp { light: ElpLight::INSIDE_GEOMETRY, work: Work { validity_rays: 9, ..Work::default() }, tape: [8; 16], digest: [7; 16], shading_box: (Vec3::ZERO, Vec3::ZERO), escaped: false, reach: Some((Vec3::NEG_ONE, Vec3::ONE)) },
            ],
        }
    }

    fn tapes() -> Vec<Tape> {
        let hit = |triangle: u32, _: f32| Some(triangle);
        let shadow = |light, blocked| Shadow { light, blocked };
        vec![
            Tape {
                validity: vec![hit(3, 0.1), None, hit(70_000, 0.9)],
                paths: vec![0, 2, 2],
                vertices: vec![Vertex { hit: hit(0, 0.7), shadows_start: 0 }, Vertex { hit: None, shadows_start: 2 }, Vertex { hit: hit(200, -0.0), shadows_start: 2 }],
                shadows: vec![shadow(0, true), shadow(1, false), shadow(1, true)],
                direct: vec![shadow(1, false)],
                normals: vec![None, hit(3, 0.5)],
            },
            Tape { validity: vec![hit(3, 0.0)], ..Tape::default() },
        ]
    }

    #[test]
    fn heads_and_tapes_round_trip_and_damage_is_refused() {
        let h = head();
        let bytes = h.encode();
        assert_eq!(Head::decode(&bytes), Some(h.clone()));
        for cut in [0, 1, 40, bytes.len() / 2, bytes.len() - 1] {
            assert_eq!(Head::decode(&bytes[..cut]), None, "cut at {cut}");
        }
        for at in (0..bytes.len()).step_by(7) {
            let mut flipped = bytes.clone();
            flipped[at] ^= 0x10;
            assert_eq!(Head::decode(&flipped), None, "flip at {at}");
        }

        let tapes = tapes();
        let elps: Vec<Vec<u8>> = tapes.iter().map(|t| encode_tape(t, |t| h.triangles.iter().position(|&s| s == t).unwrap() as u32)).collect();
        let stored: ElpTapes = elps.iter().cloned().map(Some).collect();
        let mut h = h;
        h.elps.iter_mut().zip(&elps).for_each(|(e, bytes)| e.tape = checksum(bytes));
        let cell = CellTape::new(&stored, &h);
        for (k, b) in tapes.iter().enumerate() {
            let a = cell.decode(k, &h.triangles, 2).unwrap();
            assert!(a.same_as(b, &h.lights, &h.lights), "{a:?} vs {b:?}");
        }
        let swapped: ElpTapes = stored.iter().rev().cloned().collect();
        assert!(CellTape::new(&swapped, &h).decode(0, &h.triangles, 2).is_none(), "another ELP's tape");
        assert!(cell.decode(0, &h.triangles, 1).is_none(), "a light past the list");
        assert!(CellTape::new(&stored[..1], &h).decode(1, &h.triangles, 2).is_none(), "a tape not stored");
        assert!(cell.decode(0, &h.triangles[..2], 2).is_none(), "a slot past the list");
        assert!(cell.decode(0, &[0, EMPTY_SLOT, 200, 70_000], 2).is_none(), "an empty slot named");
        // Resolved through a remap, a gone triangle stays gone.
        let remapped = cell.decode(0, &[5, GONE_FOR_TEST, 6, 7], 2).unwrap();
        assert_eq!(remapped.validity[0], Some(GONE_FOR_TEST));
    }

    const GONE_FOR_TEST: u32 = super::super::geometry::GONE;

    #[test]
    fn scene_keys_order_cells_of_one_scene_together() {
        let k = SceneKey([1; 16]);
        for c in [IVec3::new(-5, 3, i32::MIN), IVec3::ZERO, IVec3::MAX] {
            assert_eq!(SceneKey::cell(&k.key(c)), c);
        }
        assert!(k.key(IVec3::new(-1, 0, 0)) < k.key(IVec3::new(0, 0, 0)));
    }

    #[test]
    fn stores_reopen_lock_keep_named_tables_and_rebuild_foreign_or_corrupt_files() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(".lpnn/cache.redb");
        let scene = SceneKey([2; 16]);
        let entry = |v| super::super::geometry::Entry { v, material: 0, closed: false };
        let (t1, t2) = (Table::new(vec![entry([Vec3::ZERO, Vec3::X, Vec3::Y])]), Table::new(vec![entry([Vec3::ZERO, Vec3::Y, Vec3::Z])]));
        let tapes = |whole, elps: &[(u32, u8)]| TapeWrite { whole, elps: elps.iter().map(|&(k, b)| (k, vec![b])).collect() };
        let writes = Writes { heads: vec![(IVec3::ONE, vec![1, 2, 3])], tapes: vec![(IVec3::ONE, tapes(true, &[(0, 4), (2, 5)])), (IVec3::ZERO, tapes(true, &[(1, 6)]))], removes: vec![] };
        {
            let store = Store::open(&path).unwrap();
            assert!(store.rebuilt.is_none());
            store.write(scene, &writes, &t1, &[t1.id]).unwrap();
            assert!(matches!(Store::open(&path), Err(StoreError::Locked { .. })), "a second opener is refused");
        }
        let store = Store::open(&path).unwrap();
        assert_eq!(store.heads(scene).unwrap(), vec![(IVec3::ONE, vec![1, 2, 3])], "survives a reopen");
        assert_eq!(store.tapes(scene, &[IVec3::ONE, IVec3::NEG_ONE]).unwrap(), vec![vec![Some(vec![4]), None, Some(vec![5])], vec![]]);
        // Only the ELPs written change, unless the cell is written whole.
        let edits = Writes { tapes: vec![(IVec3::ONE, tapes(false, &[(1, 7)])), (IVec3::ZERO, tapes(true, &[(0, 8)]))], ..Writes::default() };
        store.write(scene, &edits, &t1, &[t1.id]).unwrap();
        assert_eq!(store.tapes(scene, &[IVec3::ONE, IVec3::ZERO]).unwrap(), vec![vec![Some(vec![4]), Some(vec![7]), Some(vec![5])], vec![Some(vec![8])]]);
        assert_eq!(store.table(scene, t1.id).unwrap(), Some(t1.clone()));
        store.write(scene, &Writes { removes: vec![IVec3::ONE], ..Writes::default() }, &t2, &[t1.id, t2.id]).unwrap();
        assert!(store.heads(scene).unwrap().is_empty());
        assert_eq!(store.tapes(scene, &[IVec3::ONE, IVec3::ZERO]).unwrap(), vec![vec![], vec![Some(vec![8])]], "a removed cell's tapes go");
        assert_eq!(store.table(scene, t2.id).unwrap(), Some(t2.clone()));
        store.write(scene, &Writes::default(), &t2, &[t2.id]).unwrap();
        assert_eq!(store.table(scene, t1.id).unwrap(), None, "a table no head names is dropped");
        drop(store);

        std::fs::write(&path, b"not a redb file at all, just some bytes").unwrap();
        let store = Store::open(&path).unwrap();
        assert!(store.rebuilt.is_some(), "corrupt file rebuilt");
        let txn = store.db.read().unwrap().as_ref().unwrap().begin_write().unwrap();
        txn.open_table(META).unwrap().insert("schema", "lpnn-cache 0, lpnnd 0.0.0").unwrap();
        txn.commit().unwrap();
        drop(store);
        let store = Store::open(&path).unwrap();
        assert!(store.rebuilt.as_deref().is_some_and(|why| why.contains("lpnn-cache 0")), "{:?}", store.rebuilt);
    }
}
