//! The on-disk store: a redb database (the only redb user) with two tables.
//!
//! - `meta` (`&str → &str`): `"schema"` → [`schema_tag`], the cache schema and the lpnnd version
//!   that wrote it. Any other value, or a file redb cannot open, is rebuilt with a warning.
//! - `cells` (`[u8; 28] → &[u8]`): key = the scene key (16 bytes, blake3 of the scene's
//!   canonical path) then the cell's coordinates x, y, z (big-endian i32 with the sign bit
//!   flipped, so one scene's cells are one contiguous range); value = a [`Record`].
//!
//! A record, little-endian throughout:
//!
//! ```text
//! digest        32 B   blake3 of everything the cell's result depends on (see cache/mod.rs)
//! elps lo, hi   6 × i32  the lattice range of the cell's ELPs when traced
//! flags         u8     bit 0: a path saw the sky; bit 1: lights were evaluated outside the space
//! work          6 × u64  validity, primary, bounce rays, spot-cone tests, emission, sky terms
//! shadow rays   u16 n, then n × (u16 light index, u64 rays)   (lights with any)
//! footprint     cell set: the cells the rays passed through
//! materials     u32 n, then n × u64: the bitset of the materials hit
//! lit cells     cell set: the cells where lights were evaluated
//! per ELP       u8 valid; if valid: f32 occlusion, f32 normal variance, 27 × f32 SH (coefficient-major)
//! ```
//!
//! A cell set (indices into the scene's cell space, ascending runs `start..end` of them) is
//! whichever is shorter of `u8 0, u32 n, n × u64` (a bitset) and `u8 1, varint n, n × (varint
//! start − previous end, varint end − start − 1)` (the runs; the first from 0; varints are
//! LEB128). Footprints are blobs of space, so runs of cells along x take a few bytes each where
//! a bitset would cost a bit per cell of the whole space.
//!
//! Crash safety is redb's: a commit is durable and atomic, so `kill -9` leaves the last
//! committed state. One process at a time: redb locks the file, and a second opener is told.

use super::cells::{CellRuns, IndexSet, MAX_CELLS};
use crate::grid::Elp;
use crate::sh::Sh9Rgb;
use crate::transport::{ElpLight, Work};
use glam::IVec3;
use redb::{Database, DatabaseError, ReadableDatabase, ReadableTable, TableDefinition};
use std::path::{Path, PathBuf};

/// Bump when the record layout or anything transport computes changes meaning.
pub const SCHEMA: u32 = 3;

const CELLS: TableDefinition<[u8; 28], &[u8]> = TableDefinition::new("cells");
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
}

/// An open cache file.
pub struct Store {
    db: Database,
    path: PathBuf,
    /// Why the file found there was replaced by an empty one, if it was.
    pub rebuilt: Option<String>,
}

/// Identifies a scene's records: blake3 of its canonical path.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SceneKey([u8; 16]);

impl SceneKey {
    pub fn of(scene: &Path) -> SceneKey {
        let path = scene.canonicalize().unwrap_or_else(|_| scene.to_path_buf());
        let hash = blake3::hash(path.to_string_lossy().as_bytes());
        SceneKey(hash.as_bytes()[..16].try_into().expect("16 of 32 bytes"))
    }

    fn key(&self, cell: IVec3) -> [u8; 28] {
        let mut key = [0u8; 28];
        key[..16].copy_from_slice(&self.0);
        for (axis, c) in cell.to_array().into_iter().enumerate() {
            key[16 + 4 * axis..20 + 4 * axis].copy_from_slice(&((c as u32) ^ 0x8000_0000).to_be_bytes());
        }
        key
    }

    fn cell(key: &[u8; 28]) -> IVec3 {
        let c = |axis: usize| (u32::from_be_bytes(key[16 + 4 * axis..20 + 4 * axis].try_into().expect("4 bytes")) ^ 0x8000_0000) as i32;
        IVec3::new(c(0), c(1), c(2))
    }
}

enum OpenFailure {
    Locked,
    Unusable(String),
}

impl Store {
    /// Opens (or creates) the store at `path`; a file that is not a store this build can read is
    /// replaced by an empty one, with a warning.
    pub fn open(path: &Path) -> Result<Store, StoreError> {
        let fail = |why: String| StoreError::Open { path: path.display().to_string(), why };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| fail(format!("cannot create {}: {e}", dir.display())))?;
        }
        match Store::try_open(path) {
            Ok(store) => Ok(store),
            Err(OpenFailure::Locked) => Err(StoreError::Locked { path: path.display().to_string() }),
            Err(OpenFailure::Unusable(why)) => {
                tracing::warn!("{}: {why}; rebuilding the cache from scratch", path.display());
                std::fs::remove_file(path).map_err(|e| fail(format!("cannot remove the unusable file: {e}")))?;
                let mut store = Store::try_open(path).map_err(|f| match f {
                    OpenFailure::Locked => StoreError::Locked { path: path.display().to_string() },
                    OpenFailure::Unusable(why) => fail(why),
                })?;
                store.rebuilt = Some(why);
                Ok(store)
            }
        }
    }

    fn try_open(path: &Path) -> Result<Store, OpenFailure> {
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
            txn.open_table(CELLS).map_err(|e| unusable(e.into()))?;
        }
        txn.commit().map_err(|e| unusable(e.into()))?;
        Ok(Store { db, path: path.to_path_buf(), rebuilt: None })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Every stored record of `scene`, by cell.
    pub fn records(&self, scene: SceneKey) -> Result<Vec<(IVec3, Vec<u8>)>, redb::Error> {
        let txn = self.db.begin_read()?;
        let table = txn.open_table(CELLS)?;
        let lo = scene.key(IVec3::MIN);
        let hi = scene.key(IVec3::MAX);
        let mut out = Vec::new();
        for entry in table.range(lo..=hi)? {
            let (key, value) = entry?;
            out.push((SceneKey::cell(&key.value()), value.value().to_vec()));
        }
        Ok(out)
    }

    /// In one durable transaction: stores `puts` and deletes `removes` for `scene`.
    pub fn write(&self, scene: SceneKey, puts: &[(IVec3, Vec<u8>)], removes: &[IVec3]) -> Result<(), redb::Error> {
        let txn = self.db.begin_write()?;
        {
            let mut table = txn.open_table(CELLS)?;
            for (cell, bytes) in puts {
                table.insert(scene.key(*cell), bytes.as_slice())?;
            }
            for cell in removes {
                table.remove(scene.key(*cell))?;
            }
        }
        txn.commit()?;
        Ok(())
    }

    /// Bytes of the store file on disk.
    pub fn file_bytes(&self) -> u64 {
        std::fs::metadata(&self.path).map_or(0, |m| m.len())
    }
}

/// One ELP cell's stored results and what they depended on.
#[derive(Clone, Debug, PartialEq)]
pub struct Record {
    pub digest: [u8; 32],
    /// Lattice range of the cell's ELPs (inclusive).
    pub elps_lo: IVec3,
    pub elps_hi: IVec3,
    pub escaped: bool,
    pub lit_outside: bool,
    /// The cell's work, `channels` left at 0 (it is the plan's).
    pub work: Work,
    pub footprint: CellRuns,
    pub materials: IndexSet,
    pub lit: CellRuns,
    /// In canonical order over `elps_lo..=elps_hi`.
    pub elps: Vec<ElpLight>,
}

impl Record {
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(128 + 4 * self.footprint.0.len() + 113 * self.elps.len());
        out.extend(self.digest);
        for c in self.elps_lo.to_array().into_iter().chain(self.elps_hi.to_array()) {
            out.extend(c.to_le_bytes());
        }
        out.push(u8::from(self.escaped) | u8::from(self.lit_outside) << 1);
        let w = &self.work;
        for n in [w.validity_rays, w.primary_rays, w.bounce_rays, w.spot_cone_tests, w.emission_terms, w.sky_terms] {
            out.extend(n.to_le_bytes());
        }
        let shadow: Vec<(u16, u64)> = w.shadow_rays.iter().enumerate().filter(|(_, &n)| n > 0).map(|(i, &n)| (i as u16, n)).collect();
        out.extend((shadow.len() as u16).to_le_bytes());
        for (i, n) in shadow {
            out.extend(i.to_le_bytes());
            out.extend(n.to_le_bytes());
        }
        encode_set(&self.footprint, &mut out);
        out.extend((self.materials.0.len() as u32).to_le_bytes());
        self.materials.0.iter().for_each(|w| out.extend(w.to_le_bytes()));
        encode_set(&self.lit, &mut out);
        for elp in &self.elps {
            out.push(u8::from(elp.valid));
            if elp.valid {
                out.extend(elp.occlusion.to_le_bytes());
                out.extend(elp.normal_variance.to_le_bytes());
                for c in elp.sh.to_array() {
                    out.extend(c.to_le_bytes());
                }
            }
        }
        out
    }

    /// `None` for bytes that are not a whole record (a cell then counts as not cached).
    pub fn decode(bytes: &[u8]) -> Option<Record> {
        let mut r = Reader(bytes);
        let digest = r.take::<32>()?;
        let (elps_lo, elps_hi) = (r.ivec3()?, r.ivec3()?);
        let flags = r.u8()?;
        let (escaped, lit_outside) = (flags & 1 != 0, flags & 2 != 0);
        let mut work = Work { validity_rays: r.u64()?, primary_rays: r.u64()?, bounce_rays: r.u64()?, spot_cone_tests: r.u64()?, emission_terms: r.u64()?, sky_terms: r.u64()?, ..Work::default() };
        for _ in 0..r.u16()? {
            let (i, n) = (r.u16()? as usize, r.u64()?);
            if work.shadow_rays.len() <= i {
                work.shadow_rays.resize(i + 1, 0);
            }
            work.shadow_rays[i] = n;
        }
        let footprint = r.cell_set()?;
        let n_words = r.u32()? as usize;
        if n_words.checked_mul(8)? > r.0.len() {
            return None;
        }
        let materials = IndexSet((0..n_words).map(|_| r.u64()).collect::<Option<Vec<u64>>>()?);
        let lit = r.cell_set()?;
        let dims = elps_hi - elps_lo + IVec3::ONE;
        if dims.cmplt(IVec3::ONE).any() || dims.cmpgt(IVec3::splat(64)).any() {
            return None;
        }
        let mut elps = Vec::with_capacity((dims.x * dims.y * dims.z) as usize);
        for _ in 0..dims.x * dims.y * dims.z {
            let valid = r.u8()? != 0;
            elps.push(match valid {
                true => {
                    let (occlusion, normal_variance) = (r.f32()?, r.f32()?);
                    let mut sh = [0f32; 27];
                    for c in &mut sh {
                        *c = r.f32()?;
                    }
                    ElpLight { sh: Sh9Rgb::from_array(sh), valid, occlusion, normal_variance }
                }
                false => ElpLight::INSIDE_GEOMETRY,
            });
        }
        r.0.is_empty().then_some(Record { digest, elps_lo, elps_hi, escaped, lit_outside, work, footprint, materials, lit, elps })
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

fn encode_set(set: &CellRuns, out: &mut Vec<u8>) {
    let mut runs = Vec::new();
    write_varint(set.0.len() as u32, &mut runs);
    let mut end = 0;
    for &(start, next_end) in &set.0 {
        write_varint(start - end, &mut runs);
        write_varint(next_end - start - 1, &mut runs);
        end = next_end;
    }
    let words = end.div_ceil(64) as usize;
    if runs.len() < 4 + 8 * words {
        out.push(1);
        out.extend(runs);
    } else {
        out.push(0);
        out.extend((words as u32).to_le_bytes());
        set.to_set().0.iter().for_each(|w| out.extend(w.to_le_bytes()));
    }
}

fn write_varint(mut n: u32, out: &mut Vec<u8>) {
    while n >= 0x80 {
        out.push(n as u8 | 0x80);
        n >>= 7;
    }
    out.push(n as u8);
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
    fn u16(&mut self) -> Option<u16> {
        self.take().map(u16::from_le_bytes)
    }
    fn u32(&mut self) -> Option<u32> {
        self.take().map(u32::from_le_bytes)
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
    fn varint(&mut self) -> Option<u32> {
        let mut n = 0u32;
        for shift in (0..35).step_by(7) {
            let byte = self.u8()?;
            n |= u32::from(byte & 0x7f).checked_shl(shift)?;
            if byte & 0x80 == 0 {
                return Some(n);
            }
        }
        None
    }
    /// A cell set; `None` when the bytes run out (never allocating more than they hold) or it
    /// reaches past [`MAX_CELLS`].
    fn cell_set(&mut self) -> Option<CellRuns> {
        match self.u8()? {
            0 => {
                let n = self.u32()? as usize;
                if n.checked_mul(8)? > self.0.len() || n * 64 > MAX_CELLS as usize {
                    return None;
                }
                (0..n).map(|_| self.u64()).collect::<Option<Vec<u64>>>().map(|words| IndexSet(words).runs())
            }
            1 => {
                let n = self.varint()? as usize;
                if n.checked_mul(2)? > self.0.len() {
                    return None;
                }
                let mut runs = Vec::with_capacity(n);
                let mut end = 0u64;
                for _ in 0..n {
                    let start = end + u64::from(self.varint()?);
                    end = start + u64::from(self.varint()?) + 1;
                    if end > MAX_CELLS {
                        return None;
                    }
                    runs.push((start as u32, end as u32));
                }
                Some(CellRuns(runs))
            }
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record() -> Record {
        let mut sh = [0f32; 27];
        sh.iter_mut().enumerate().for_each(|(i, c)| *c = i as f32 * 0.5 - 3.0);
        Record {
            digest: [7; 32],
            elps_lo: IVec3::new(-4, 0, 8),
            elps_hi: IVec3::new(-3, 0, 8),
            escaped: true,
            lit_outside: false,
            work: Work { validity_rays: 1, primary_rays: 2, bounce_rays: 3, shadow_rays: vec![0, 5, 0, 9], spot_cone_tests: 4, emission_terms: 6, sky_terms: 7, channels: 0 },
            // Every other cell: a bitset is shorter than its runs; `lit`'s runs are shorter.
            footprint: CellRuns((0..70).map(|i| (2 * i, 2 * i + 1)).collect()),
            materials: IndexSet::from_indices(&[2]),
            lit: IndexSet(vec![u64::MAX, 5]).runs(),
            elps: vec![ElpLight { sh: Sh9Rgb::from_array(sh), valid: true, occlusion: 0.25, normal_variance: 0.125 }, ElpLight::INSIDE_GEOMETRY],
        }
    }

    #[test]
    fn records_round_trip_and_truncations_are_refused() {
        let r = record();
        let bytes = r.encode();
        assert_eq!(Record::decode(&bytes), Some(r));
        for cut in [0, 1, 40, bytes.len() / 2, bytes.len() - 1] {
            assert_eq!(Record::decode(&bytes[..cut]), None, "cut at {cut}");
        }
        let mut longer = bytes.clone();
        longer.push(0);
        assert_eq!(Record::decode(&longer), None);
    }

    #[test]
    fn scene_keys_order_cells_of_one_scene_together() {
        let k = SceneKey([1; 16]);
        for c in [IVec3::new(-5, 3, i32::MIN), IVec3::ZERO, IVec3::MAX] {
            assert_eq!(SceneKey::cell(&k.key(c)), c);
        }
        assert!(k.key(IVec3::new(-1, 0, 0)) < k.key(IVec3::new(0, 0, 0)));
    }

    #[test]
    fn stores_reopen_lock_and_rebuild_foreign_or_corrupt_files() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(".lpnn/cache.redb");
        let scene = SceneKey([2; 16]);
        {
            let store = Store::open(&path).unwrap();
            assert!(store.rebuilt.is_none());
            store.write(scene, &[(IVec3::ONE, vec![1, 2, 3])], &[]).unwrap();
            assert!(matches!(Store::open(&path), Err(StoreError::Locked { .. })), "a second opener is refused");
        }
        let store = Store::open(&path).unwrap();
        assert_eq!(store.records(scene).unwrap(), vec![(IVec3::ONE, vec![1, 2, 3])], "survives a reopen");
        store.write(scene, &[], &[IVec3::ONE]).unwrap();
        assert!(store.records(scene).unwrap().is_empty());
        drop(store);

        std::fs::write(&path, b"not a redb file at all, just some bytes").unwrap();
        let store = Store::open(&path).unwrap();
        assert!(store.rebuilt.is_some(), "corrupt file rebuilt");
        let txn = store.db.begin_write().unwrap();
        txn.open_table(META).unwrap().insert("schema", "lpnn-cache 0, lpnnd 0.0.0").unwrap();
        txn.commit().unwrap();
        drop(store);
        let store = Store::open(&path).unwrap();
        assert!(store.rebuilt.as_deref().is_some_and(|why| why.contains("lpnn-cache 0")), "{:?}", store.rebuilt);
    }
}
