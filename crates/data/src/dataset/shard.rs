//! The binary occupancy files: shards of bit-packed grids and the index that locates each sample.
//!
//! All integers little-endian.
//!
//! * Shard: header `"SNOCCSHD"`, `u32` version (1), `u32` Z, X, Y (24 bytes); then samples back
//!   to back, each `GridSpec::packed_bytes` long (bit layout in `crate::occupancy`).
//! * Index: header `"SNOCCIDX"`, `u32` version (1), `u32` entry size (16), `u64` sample count
//!   (24 bytes); then one entry per sample: `u32` shard number, `u32` CRC-32 (IEEE) of the
//!   sample's bytes, `u64` byte offset of the sample in its shard.
//!
//! Reading a sample costs two positioned reads (its 16-byte entry, then its bytes) and no memory
//! beyond the sample: the index is not held in memory.

use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use super::error::{DatasetError, Location};
use super::manifest::{Manifest, OccupancyFiles};
use crate::grid::GridSpec;
use crate::occupancy::OccupancyGrid;

const SHARD_MAGIC: &[u8; 8] = b"SNOCCSHD";
const INDEX_MAGIC: &[u8; 8] = b"SNOCCIDX";
const BINARY_VERSION: u32 = 1;
const HEADER_BYTES: u64 = 24;
const ENTRY_BYTES: u64 = 16;

/// Where one sample is and what its bytes hash to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct IndexEntry {
    pub shard: u32,
    pub crc: u32,
    pub offset: u64,
}

impl IndexEntry {
    fn to_bytes(self) -> [u8; 16] {
        let mut b = [0; 16];
        b[..4].copy_from_slice(&self.shard.to_le_bytes());
        b[4..8].copy_from_slice(&self.crc.to_le_bytes());
        b[8..].copy_from_slice(&self.offset.to_le_bytes());
        b
    }

    fn from_bytes(b: &[u8; 16]) -> Self {
        let u32_at = |i: usize| u32::from_le_bytes(b[i..i + 4].try_into().expect("4 bytes"));
        Self {
            shard: u32_at(0),
            crc: u32_at(4),
            offset: u64::from_le_bytes(b[8..].try_into().expect("8 bytes")),
        }
    }
}

fn header(magic: &[u8; 8], a: u32, b: u32, c: u32) -> [u8; 24] {
    let mut h = [0; 24];
    h[..8].copy_from_slice(magic);
    h[8..12].copy_from_slice(&BINARY_VERSION.to_le_bytes());
    h[12..16].copy_from_slice(&a.to_le_bytes());
    h[16..20].copy_from_slice(&b.to_le_bytes());
    h[20..24].copy_from_slice(&c.to_le_bytes());
    h
}

fn shard_header(spec: &GridSpec) -> [u8; 24] {
    let [z, x, y] = spec.shape_zxy().map(|n| n as u32);
    header(SHARD_MAGIC, z, x, y)
}

fn index_header(count: u64) -> [u8; 24] {
    header(INDEX_MAGIC, ENTRY_BYTES as u32, count as u32, (count >> 32) as u32)
}

#[cfg(unix)]
fn read_exact_at(file: &File, buf: &mut [u8], offset: u64) -> std::io::Result<()> {
    std::os::unix::fs::FileExt::read_exact_at(file, buf, offset)
}

#[cfg(windows)]
fn read_exact_at(file: &File, mut buf: &mut [u8], mut offset: u64) -> std::io::Result<()> {
    while !buf.is_empty() {
        match std::os::windows::fs::FileExt::seek_read(file, buf, offset)? {
            0 => return Err(std::io::ErrorKind::UnexpectedEof.into()),
            n => {
                buf = &mut buf[n..];
                offset += n as u64;
            }
        }
    }
    Ok(())
}

/// Writes the shards and the index of a dataset being created.
pub(crate) struct ShardSetWriter {
    root: PathBuf,
    spec: GridSpec,
    samples_per_shard: u64,
    current: Option<BufWriter<File>>,
    in_current: u64,
    shards: Vec<String>,
    index: BufWriter<File>,
    count: u64,
}

impl ShardSetWriter {
    pub fn create(root: &Path, spec: GridSpec, samples_per_shard: u64) -> Result<Self, DatasetError> {
        let index_path = root.join(super::OCCUPANCY_INDEX_FILE);
        let dir = index_path.parent().expect("index path has a parent");
        std::fs::create_dir_all(dir).map_err(|e| DatasetError::io(dir, e))?;
        let mut index =
            BufWriter::new(File::create(&index_path).map_err(|e| DatasetError::io(&index_path, e))?);
        index.write_all(&index_header(0)).map_err(|e| DatasetError::io(&index_path, e))?;
        Ok(Self {
            root: root.to_owned(),
            spec,
            samples_per_shard: samples_per_shard.max(1),
            current: None,
            in_current: 0,
            shards: Vec::new(),
            index,
            count: 0,
        })
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    /// Appends a grid; returns its sample index.
    pub fn append(&mut self, grid: &OccupancyGrid) -> Result<u64, DatasetError> {
        if grid.spec() != &self.spec {
            return Err(DatasetError::invalid(
                self.root.join(super::OCCUPANCY_INDEX_FILE),
                Location::Sample(self.count),
                format!("grid spec {:?} does not match the dataset's {:?}", grid.spec(), self.spec),
            ));
        }
        if self.current.is_none() || self.in_current == self.samples_per_shard {
            self.start_shard()?;
        }
        let shard_path = self.root.join(self.shards.last().expect("a shard is open"));
        let out = self.current.as_mut().expect("a shard is open");
        let offset = HEADER_BYTES + self.in_current * self.spec.packed_bytes() as u64;
        out.write_all(grid.packed()).map_err(|e| DatasetError::io(&shard_path, e))?;
        let entry =
            IndexEntry { shard: self.shards.len() as u32 - 1, crc: crc32fast::hash(grid.packed()), offset };
        let index_path = self.root.join(super::OCCUPANCY_INDEX_FILE);
        self.index.write_all(&entry.to_bytes()).map_err(|e| DatasetError::io(&index_path, e))?;
        self.in_current += 1;
        self.count += 1;
        Ok(self.count - 1)
    }

    fn start_shard(&mut self) -> Result<(), DatasetError> {
        self.close_shard()?;
        let name = format!("occupancy/shard-{:05}.bin", self.shards.len());
        let path = self.root.join(&name);
        let mut out = BufWriter::new(File::create(&path).map_err(|e| DatasetError::io(&path, e))?);
        out.write_all(&shard_header(&self.spec)).map_err(|e| DatasetError::io(&path, e))?;
        self.shards.push(name);
        self.current = Some(out);
        self.in_current = 0;
        Ok(())
    }

    fn close_shard(&mut self) -> Result<(), DatasetError> {
        if let Some(out) = self.current.take() {
            let path = self.root.join(self.shards.last().expect("a shard is open"));
            let file = out.into_inner().map_err(|e| DatasetError::io(&path, e.into_error()))?;
            file.sync_all().map_err(|e| DatasetError::io(&path, e))?;
        }
        Ok(())
    }

    /// Flushes everything, writes the final sample count into the index header.
    pub fn finish(mut self) -> Result<OccupancyFiles, DatasetError> {
        self.close_shard()?;
        let index_path = self.root.join(super::OCCUPANCY_INDEX_FILE);
        let io = |e| DatasetError::io(&index_path, e);
        let mut file = self.index.into_inner().map_err(|e| io(e.into_error()))?;
        file.seek(SeekFrom::Start(0)).map_err(io)?;
        file.write_all(&index_header(self.count)).map_err(io)?;
        file.sync_all().map_err(io)?;
        Ok(OccupancyFiles { index: super::OCCUPANCY_INDEX_FILE.to_owned(), shards: self.shards })
    }
}

/// Reads a dataset's occupancy by sample index; shareable across threads.
#[derive(Debug)]
pub(crate) struct OccupancyStore {
    spec: GridSpec,
    count: u64,
    index_path: PathBuf,
    index: File,
    shard_paths: Vec<PathBuf>,
    shards: Vec<File>,
    shard_lens: Vec<u64>,
}

fn read_header(file: &mut File, path: &Path, magic: &[u8; 8]) -> Result<[u32; 3], DatasetError> {
    let mut h = [0u8; HEADER_BYTES as usize];
    file.read_exact(&mut h).map_err(|e| {
        DatasetError::invalid(
            path,
            Location::File,
            format!("cannot read the {HEADER_BYTES}-byte header: {e}"),
        )
    })?;
    if &h[..8] != magic {
        return Err(DatasetError::invalid(path, Location::File, format!("bad magic; expected {magic:?}")));
    }
    let u32_at = |i: usize| u32::from_le_bytes(h[i..i + 4].try_into().expect("4 bytes"));
    if u32_at(8) != BINARY_VERSION {
        return Err(DatasetError::invalid(
            path,
            Location::File,
            format!("unknown binary version {}; expected {BINARY_VERSION}", u32_at(8)),
        ));
    }
    Ok([u32_at(12), u32_at(16), u32_at(20)])
}

fn open_file(path: &Path) -> Result<(File, u64), DatasetError> {
    let file = File::open(path).map_err(|e| DatasetError::io(path, e))?;
    let len = file.metadata().map_err(|e| DatasetError::io(path, e))?.len();
    Ok((file, len))
}

impl OccupancyStore {
    /// Opens the index and shards and checks their headers against the manifest. Returns every
    /// header problem found; the entries are checked by [`OccupancyStore::check_entries`].
    pub fn open(root: &Path, manifest: &Manifest) -> Result<Self, Vec<DatasetError>> {
        let mut problems = Vec::new();
        let index_path = root.join(&manifest.occupancy.index);
        let index = open_file(&index_path).and_then(|(mut file, len)| {
            let [entry_bytes, lo, hi] = read_header(&mut file, &index_path, INDEX_MAGIC)?;
            let count = u64::from(lo) | (u64::from(hi) << 32);
            if u64::from(entry_bytes) != ENTRY_BYTES {
                return Err(DatasetError::invalid(
                    &index_path,
                    Location::File,
                    format!("entry size {entry_bytes}; expected {ENTRY_BYTES}"),
                ));
            }
            if count != manifest.counts.occupancy_samples {
                return Err(DatasetError::invalid(
                    &index_path,
                    Location::File,
                    format!("holds {count} samples; the manifest says {}", manifest.counts.occupancy_samples),
                ));
            }
            let expected = HEADER_BYTES + count * ENTRY_BYTES;
            if len != expected {
                return Err(DatasetError::invalid(
                    &index_path,
                    Location::File,
                    format!("is {len} bytes; {count} entries need {expected} (truncated or padded)"),
                ));
            }
            Ok(file)
        });
        let index = index.map_err(|e| problems.push(e)).ok();
        let expected_shape = manifest.grid.shape_zxy().map(|n| n as u32);
        let (mut shard_paths, mut shards, mut shard_lens) = (Vec::new(), Vec::new(), Vec::new());
        for name in &manifest.occupancy.shards {
            let path = root.join(name);
            let opened = open_file(&path).and_then(|(mut file, len)| {
                let shape = read_header(&mut file, &path, SHARD_MAGIC)?;
                if shape != expected_shape {
                    return Err(DatasetError::invalid(
                        &path,
                        Location::File,
                        format!(
                            "grid [Z, X, Y] = {shape:?} does not match the manifest's {expected_shape:?}"
                        ),
                    ));
                }
                Ok((file, len))
            });
            match opened {
                Ok((file, len)) => {
                    shards.push(file);
                    shard_lens.push(len);
                }
                Err(e) => problems.push(e),
            }
            shard_paths.push(path);
        }
        match index {
            Some(index) if problems.is_empty() => Ok(Self {
                spec: manifest.grid,
                count: manifest.counts.occupancy_samples,
                index_path,
                index,
                shard_paths,
                shards,
                shard_lens,
            }),
            _ => Err(problems),
        }
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    /// Streams the index once and reports each entry that points outside its shard (or at a
    /// shard that does not exist) to `report`; stops early when `report` returns `false`.
    pub fn check_entries(&self, report: &mut dyn FnMut(DatasetError) -> bool) {
        let bytes = self.spec.packed_bytes() as u64;
        let mut reader = BufReader::new(&self.index);
        if let Err(e) = reader.seek(SeekFrom::Start(HEADER_BYTES)) {
            report(DatasetError::io(&self.index_path, e));
            return;
        }
        let mut buf = [0u8; ENTRY_BYTES as usize];
        for sample in 0..self.count {
            if let Err(e) = reader.read_exact(&mut buf) {
                report(DatasetError::Io {
                    path: self.index_path.clone(),
                    at: Location::Sample(sample),
                    source: e,
                });
                return;
            }
            if let Err(e) = self.check_entry(sample, IndexEntry::from_bytes(&buf), bytes)
                && !report(e)
            {
                return;
            }
        }
    }

    fn check_entry(&self, sample: u64, entry: IndexEntry, bytes: u64) -> Result<(), DatasetError> {
        let Some(&len) = self.shard_lens.get(entry.shard as usize) else {
            return Err(DatasetError::invalid(
                &self.index_path,
                Location::Sample(sample),
                format!("points at shard {}; the manifest lists {}", entry.shard, self.shards.len()),
            ));
        };
        let end = entry.offset.checked_add(bytes);
        if entry.offset < HEADER_BYTES || end.is_none_or(|end| end > len) {
            return Err(DatasetError::invalid(
                &self.index_path,
                Location::Sample(sample),
                format!(
                    "bytes {}..{} lie outside shard {} ({} bytes; truncated shard or bad offset)",
                    entry.offset,
                    entry.offset.saturating_add(bytes),
                    self.shard_paths[entry.shard as usize].display(),
                    len
                ),
            ));
        }
        Ok(())
    }

    fn entry(&self, sample: u64) -> Result<IndexEntry, DatasetError> {
        if sample >= self.count {
            return Err(DatasetError::invalid(
                &self.index_path,
                Location::Sample(sample),
                format!("no such sample; the dataset has {}", self.count),
            ));
        }
        let mut buf = [0u8; ENTRY_BYTES as usize];
        read_exact_at(&self.index, &mut buf, HEADER_BYTES + sample * ENTRY_BYTES).map_err(|e| {
            DatasetError::Io { path: self.index_path.clone(), at: Location::Sample(sample), source: e }
        })?;
        let entry = IndexEntry::from_bytes(&buf);
        self.check_entry(sample, entry, self.spec.packed_bytes() as u64)?;
        Ok(entry)
    }

    /// Reads sample `sample` into `buf` (resized to the packed size) and checks its CRC.
    /// Returns the shard's path.
    pub fn read_packed(&self, sample: u64, buf: &mut Vec<u8>) -> Result<&Path, DatasetError> {
        let entry = self.entry(sample)?;
        let path = &self.shard_paths[entry.shard as usize];
        buf.resize(self.spec.packed_bytes(), 0);
        read_exact_at(&self.shards[entry.shard as usize], buf, entry.offset)
            .map_err(|e| DatasetError::Io { path: path.clone(), at: Location::Sample(sample), source: e })?;
        let crc = crc32fast::hash(buf);
        if crc != entry.crc {
            return Err(DatasetError::invalid(
                path,
                Location::Sample(sample),
                format!("CRC-32 {crc:#010x} does not match the index's {:#010x} (corrupt shard)", entry.crc),
            ));
        }
        Ok(path)
    }

    /// Reads and checks sample `sample` as a grid.
    pub fn read(&self, sample: u64) -> Result<OccupancyGrid, DatasetError> {
        let mut buf = Vec::new();
        let path = self.read_packed(sample, &mut buf)?.to_owned();
        OccupancyGrid::from_packed(self.spec, buf)
            .map_err(|e| DatasetError::invalid(path, Location::Sample(sample), e.to_string()))
    }
}
