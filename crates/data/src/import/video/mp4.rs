//! The part of ISO/IEC 14496-12 (the MP4 file format) a decoder needs: the first video track's
//! sample entry and its sample table, every sample's place in the file and its presentation time.
//!
//! ```text
//! ftyp, mdat, moov (at the start or the end)
//! moov/trak/tkhd, edts/elst              edit list: where the presentation starts in the media
//! moov/trak/mdia/mdhd                    timescale (ticks per second)
//! moov/trak/mdia/hdlr                    handler type `vide`
//! moov/trak/mdia/minf/stbl/stsd          sample entry: av01 + av1C, avc1 + avcC, ..., colr
//!                          stts, ctts    decode-time deltas, composition offsets
//!                          stsc, stco/co64, stsz   chunks, chunk offsets, sample sizes
//!                          stss          sync samples (absent: every sample is one)
//! ```
//!
//! Fragmented files (`moof`) are not read: their samples live outside `stbl`, which is then empty.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};

/// A box's type and its body.
struct Mp4Box<'a> {
    kind: [u8; 4],
    body: &'a [u8],
}

/// The boxes of `data`, in order.
fn boxes(mut data: &[u8]) -> Result<Vec<Mp4Box<'_>>, String> {
    let mut out = Vec::new();
    while !data.is_empty() {
        let (header, size) = box_header(data)?;
        let size = size.unwrap_or(data.len() as u64);
        let size = usize::try_from(size).ok().filter(|&s| s >= header && s <= data.len());
        let size = size.ok_or_else(|| format!("box `{}` overruns its parent", kind_name(&data[4..8])))?;
        out.push(Mp4Box { kind: data[4..8].try_into().unwrap_or_default(), body: &data[header..size] });
        data = &data[size..];
    }
    Ok(out)
}

/// The header length of the box at the start of `data` and its size (`None`: to the end).
fn box_header(data: &[u8]) -> Result<(usize, Option<u64>), String> {
    if data.len() < 8 {
        return Err(format!("{} trailing bytes where a box header (8 bytes) was expected", data.len()));
    }
    match u32::from_be_bytes(data[..4].try_into().unwrap_or_default()) {
        0 => Ok((8, None)),
        1 if data.len() >= 16 => {
            Ok((16, Some(u64::from_be_bytes(data[8..16].try_into().unwrap_or_default()))))
        }
        1 => Err("a 64-bit box header cut short".into()),
        size => Ok((8, Some(u64::from(size)))),
    }
}

fn kind_name(kind: &[u8]) -> String {
    kind.iter().map(|&b| if b.is_ascii_graphic() { b as char } else { '?' }).collect()
}

/// The one child of `parent` of type `kind`.
fn child<'a>(parent: &'a [u8], kind: &[u8; 4]) -> Result<&'a [u8], String> {
    boxes(parent)?
        .into_iter()
        .find(|b| &b.kind == kind)
        .map(|b| b.body)
        .ok_or_else(|| format!("no `{}` box", kind_name(kind)))
}

/// The body of `path`'s last box, descending from `parent`.
fn descend<'a>(parent: &'a [u8], path: &[&[u8; 4]]) -> Result<&'a [u8], String> {
    path.iter().try_fold(parent, |body, kind| child(body, kind))
}

/// Big-endian fields read in order from a box body, with a clear error when it is too short.
struct Fields<'a> {
    data: &'a [u8],
    at: usize,
    what: &'static str,
}

impl<'a> Fields<'a> {
    fn new(data: &'a [u8], what: &'static str) -> Self {
        Self { data, at: 0, what }
    }

    fn bytes(&mut self, n: usize) -> Result<&'a [u8], String> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.data.len());
        let end = end.ok_or_else(|| format!("`{}` box cut short at byte {}", self.what, self.data.len()))?;
        let out = &self.data[self.at..end];
        self.at = end;
        Ok(out)
    }

    fn u8(&mut self) -> Result<u8, String> {
        Ok(self.bytes(1)?[0])
    }

    fn u16(&mut self) -> Result<u16, String> {
        Ok(u16::from_be_bytes(self.bytes(2)?.try_into().unwrap_or_default()))
    }

    fn u32(&mut self) -> Result<u32, String> {
        Ok(u32::from_be_bytes(self.bytes(4)?.try_into().unwrap_or_default()))
    }

    fn u64(&mut self) -> Result<u64, String> {
        Ok(u64::from_be_bytes(self.bytes(8)?.try_into().unwrap_or_default()))
    }

    /// A full box's version (the flags are skipped).
    fn version(&mut self) -> Result<u8, String> {
        let version = self.u8()?;
        self.bytes(3)?;
        Ok(version)
    }

    /// An entry count, checked against the bytes left for entries of `entry_bytes` each.
    fn count(&mut self, entry_bytes: usize) -> Result<usize, String> {
        let n = self.u32()? as usize;
        if n.saturating_mul(entry_bytes) > self.data.len() - self.at {
            return Err(format!("`{}` box declares {n} entries but is too short for them", self.what));
        }
        Ok(n)
    }

    fn rest(&self) -> &'a [u8] {
        &self.data[self.at..]
    }
}

/// The colour description of a `colr` box of type `nclx` (ITU-T H.273 code points).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Colour {
    /// `matrix_coefficients`: 1 BT.709, 5 and 6 BT.601, 2 unspecified.
    pub matrix: u16,
    pub full_range: bool,
}

/// One sample (a coded frame): where its bytes are, and when it is shown.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sample {
    pub offset: u64,
    pub size: u32,
    /// Presentation time in the track's ticks, the edit list applied (the first shown frame at 0
    /// for an ordinary file).
    pub time: i64,
    /// A random access point: decoding may start here.
    pub sync: bool,
}

/// The video track of an MP4 file.
#[derive(Debug, Clone)]
pub struct Track {
    /// The sample entry's four-character code: `av01`, `avc1`, `avc3`, `hvc1`, `vp09`, ...
    pub entry: String,
    /// The sample entry's codec configuration box (`av1C`, `avcC`, ...), when it has one.
    pub config: Option<Vec<u8>>,
    pub colour: Option<Colour>,
    pub width: u16,
    pub height: u16,
    /// Ticks per second of [`Sample::time`].
    pub timescale: u32,
    /// In decode order.
    pub samples: Vec<Sample>,
}

impl Track {
    /// Reads the first video track of the MP4 file `file`.
    pub fn read(file: &mut File) -> Result<Self, String> {
        let length = file.metadata().map_err(|e| e.to_string())?.len();
        let moov = top_level_box(file, length, b"moov")?;
        for trak in boxes(&moov)?.into_iter().filter(|b| &b.kind == b"trak") {
            let mdia = child(trak.body, b"mdia")?;
            let mut hdlr = Fields::new(child(mdia, b"hdlr")?, "hdlr");
            hdlr.version()?;
            hdlr.u32()?;
            if hdlr.bytes(4)? == b"vide" {
                return Self::parse(trak.body, &moov, length);
            }
        }
        Err("no video track".into())
    }

    /// The track of `trak`, its samples checked to lie within the file's `length` bytes.
    fn parse(trak: &[u8], moov: &[u8], length: u64) -> Result<Self, String> {
        let mdia = child(trak, b"mdia")?;
        let timescale = timescale_of(child(mdia, b"mdhd")?, "mdhd")?;
        let stbl = descend(mdia, &[b"minf", b"stbl"])?;
        let (entry, config, colour, width, height) = sample_entry(child(stbl, b"stsd")?)?;
        let sizes = sample_sizes(child(stbl, b"stsz")?, length)?;
        let chunks = match child(stbl, b"stco") {
            Ok(stco) => chunk_offsets(stco, false)?,
            Err(_) => chunk_offsets(child(stbl, b"co64").map_err(|_| "no `stco` or `co64` box")?, true)?,
        };
        let offsets = sample_offsets(child(stbl, b"stsc")?, &chunks, &sizes)?;
        let decode_times = decode_times(child(stbl, b"stts")?, sizes.len())?;
        let composition = match child(stbl, b"ctts") {
            Ok(ctts) => composition_offsets(ctts, sizes.len())?,
            Err(_) => vec![0; sizes.len()],
        };
        let sync = match child(stbl, b"stss") {
            Ok(stss) => Some(sync_samples(stss)?),
            Err(_) => None,
        };
        let shift = match child(trak, b"edts") {
            Ok(edts) => presentation_shift(
                child(edts, b"elst")?,
                timescale_of(child(moov, b"mvhd")?, "mvhd")?,
                timescale,
            )?,
            Err(_) => 0,
        };
        let mut samples = Vec::with_capacity(sizes.len());
        for i in 0..sizes.len() {
            if offsets[i].checked_add(u64::from(sizes[i])).is_none_or(|end| end > length) {
                return Err(format!(
                    "sample {i} ({} bytes at byte {}) lies beyond the file's {length} bytes",
                    sizes[i], offsets[i]
                ));
            }
            let time = decode_times[i]
                .checked_add(composition[i])
                .and_then(|t| t.checked_sub(shift))
                .ok_or_else(|| format!("sample {i}'s presentation time overflows"))?;
            let sync = sync.as_ref().is_none_or(|s| s.binary_search(&(i as u32 + 1)).is_ok());
            samples.push(Sample { offset: offsets[i], size: sizes[i], time, sync });
        }
        Ok(Self { entry, config, colour, width, height, timescale, samples })
    }

    /// The bytes of `sample`, read from `file`.
    pub fn read_sample(file: &mut File, sample: &Sample) -> Result<Vec<u8>, String> {
        let mut bytes = vec![0; sample.size as usize];
        file.seek(SeekFrom::Start(sample.offset))
            .and_then(|_| file.read_exact(&mut bytes))
            .map_err(|e| format!("the sample at byte {}: {e}", sample.offset))?;
        Ok(bytes)
    }

    /// [`Sample::time`] in seconds.
    pub fn seconds(&self, time: i64) -> f64 {
        time as f64 / f64::from(self.timescale)
    }
}

/// The body of the first top-level box of type `kind`, found by seeking over the others (`mdat`
/// may be large).
fn top_level_box(file: &mut File, length: u64, kind: &[u8; 4]) -> Result<Vec<u8>, String> {
    let mut at = 0u64;
    while at < length {
        let mut header = [0u8; 16];
        let available = (length - at).min(16) as usize;
        file.seek(SeekFrom::Start(at))
            .and_then(|_| file.read_exact(&mut header[..available]))
            .map_err(|e| e.to_string())?;
        let (header_len, size) = box_header(&header[..available])?;
        let size = size.unwrap_or(length - at);
        if size < header_len as u64 || size > length - at {
            return Err(format!("box `{}` at byte {at} overruns the file", kind_name(&header[4..8])));
        }
        if &header[4..8] == kind {
            let mut body = vec![0; (size - header_len as u64) as usize];
            file.seek(SeekFrom::Start(at + header_len as u64))
                .and_then(|_| file.read_exact(&mut body))
                .map_err(|e| e.to_string())?;
            return Ok(body);
        }
        at += size;
    }
    Err(format!("no `{}` box: not an MP4 file, or one cut short", kind_name(kind)))
}

/// The timescale of an `mdhd` (media) or `mvhd` (movie) box: after the version, flags and the
/// creation and modification times.
fn timescale_of(body: &[u8], what: &'static str) -> Result<u32, String> {
    let mut f = Fields::new(body, what);
    let skip = if f.version()? == 1 { 16 } else { 8 };
    f.bytes(skip)?;
    match f.u32()? {
        0 => Err(format!("`{what}` gives a timescale of 0")),
        t => Ok(t),
    }
}

/// The four-character code, codec configuration, colour and size of the first sample entry.
type Entry = (String, Option<Vec<u8>>, Option<Colour>, u16, u16);

fn sample_entry(stsd: &[u8]) -> Result<Entry, String> {
    let mut f = Fields::new(stsd, "stsd");
    f.version()?;
    if f.u32()? == 0 {
        return Err("`stsd` holds no sample entry".into());
    }
    let entry = boxes(f.rest())?.into_iter().next().ok_or("`stsd` holds no sample entry")?;
    // A visual sample entry: 6 reserved bytes, the data reference index, 16 bytes of pre-defined
    // and reserved fields, then width and height; its child boxes start at byte 78.
    let mut v = Fields::new(entry.body, "visual sample entry");
    v.bytes(24)?;
    let (width, height) = (v.u16()?, v.u16()?);
    v.bytes(50)?;
    let children = boxes(v.rest())?;
    let config_kind: Option<&[u8; 4]> = match &entry.kind {
        b"av01" => Some(b"av1C"),
        b"avc1" | b"avc3" => Some(b"avcC"),
        b"hvc1" | b"hev1" => Some(b"hvcC"),
        b"vp09" => Some(b"vpcC"),
        _ => None,
    };
    let config = config_kind.and_then(|k| children.iter().find(|b| &b.kind == k)).map(|b| b.body.to_vec());
    let colour = children.iter().find(|b| &b.kind == b"colr").and_then(|b| {
        let mut c = Fields::new(b.body, "colr");
        if c.bytes(4).ok()? != b"nclx" {
            return None;
        }
        let (_primaries, _transfer, matrix) = (c.u16().ok()?, c.u16().ok()?, c.u16().ok()?);
        Some(Colour { matrix, full_range: c.u8().ok()? & 0x80 != 0 })
    });
    Ok((kind_name(&entry.kind), config, colour, width, height))
}

/// The sample sizes; a file of `length` bytes holds at most `length / size` samples of one size.
fn sample_sizes(stsz: &[u8], length: u64) -> Result<Vec<u32>, String> {
    let mut f = Fields::new(stsz, "stsz");
    f.version()?;
    let fixed = f.u32()?;
    if fixed != 0 {
        let n = f.u32()?;
        if u64::from(n) * u64::from(fixed) > length {
            return Err(format!("`stsz` declares {n} samples of {fixed} bytes, more than the file holds"));
        }
        return Ok(vec![fixed; n as usize]);
    }
    let n = f.count(4)?;
    (0..n).map(|_| f.u32()).collect()
}

fn chunk_offsets(stco: &[u8], wide: bool) -> Result<Vec<u64>, String> {
    let mut f = Fields::new(stco, if wide { "co64" } else { "stco" });
    f.version()?;
    let n = f.count(if wide { 8 } else { 4 })?;
    (0..n).map(|_| if wide { f.u64() } else { f.u32().map(u64::from) }).collect()
}

/// Every sample's file offset, from the chunks' offsets and the sample-to-chunk runs.
fn sample_offsets(stsc: &[u8], chunks: &[u64], sizes: &[u32]) -> Result<Vec<u64>, String> {
    let mut f = Fields::new(stsc, "stsc");
    f.version()?;
    let n = f.count(12)?;
    let mut runs: Vec<(usize, usize)> = Vec::with_capacity(n);
    for _ in 0..n {
        let (first_chunk, per_chunk) = (f.u32()? as usize, f.u32()? as usize);
        f.u32()?;
        if let Some(&(previous, _)) = runs.last()
            && first_chunk <= previous
        {
            return Err(format!("`stsc` runs out of order: chunk {first_chunk} after chunk {previous}"));
        }
        runs.push((first_chunk, per_chunk));
    }
    let mut offsets = Vec::with_capacity(sizes.len());
    for (r, &(first, per_chunk)) in runs.iter().enumerate() {
        let last = runs.get(r + 1).map_or(chunks.len(), |&(next, _)| next.saturating_sub(1));
        for chunk in first.max(1)..=last {
            let mut at = *chunks
                .get(chunk - 1)
                .ok_or_else(|| format!("`stsc` names chunk {chunk} of {}", chunks.len()))?;
            for _ in 0..per_chunk {
                let Some(&size) = sizes.get(offsets.len()) else { break };
                offsets.push(at);
                at = at.checked_add(u64::from(size)).ok_or("a chunk's samples overrun 64-bit offsets")?;
            }
        }
    }
    if offsets.len() != sizes.len() {
        return Err(format!("the chunks hold {} samples; `stsz` has {}", offsets.len(), sizes.len()));
    }
    Ok(offsets)
}

/// A table of `(sample count, value)` runs (`stts`, `ctts`) expanded to one value per sample, the
/// runs past `samples` cut off; `what` names the values in the error when they cover fewer.
fn per_sample_runs(table: &[u8], name: &'static str, what: &str, samples: usize) -> Result<Vec<u32>, String> {
    let mut f = Fields::new(table, name);
    f.version()?;
    let n = f.count(8)?;
    let mut values = Vec::with_capacity(samples);
    for _ in 0..n {
        let (count, value) = (f.u32()? as usize, f.u32()?);
        values.extend(std::iter::repeat_n(value, count.min(samples - values.len())));
    }
    if values.len() < samples {
        return Err(format!("`{name}` {what} {} samples; `stsz` has {samples}", values.len()));
    }
    Ok(values)
}

/// Each sample's decode time: the running sum of the `stts` deltas.
fn decode_times(stts: &[u8], samples: usize) -> Result<Vec<i64>, String> {
    let mut t = 0i64;
    per_sample_runs(stts, "stts", "times", samples)?
        .into_iter()
        .map(|delta| {
            let time = t;
            t = t.checked_add(i64::from(delta)).ok_or("`stts` times overflow")?;
            Ok(time)
        })
        .collect()
}

/// Composition offsets, read as signed in both versions, as FFmpeg reads them (writers put
/// negative offsets in version 0 boxes too).
fn composition_offsets(ctts: &[u8], samples: usize) -> Result<Vec<i64>, String> {
    let offsets = per_sample_runs(ctts, "ctts", "offsets", samples)?;
    Ok(offsets.into_iter().map(|o| i64::from(o as i32)).collect())
}

/// Sync sample numbers (1-based), ascending.
fn sync_samples(stss: &[u8]) -> Result<Vec<u32>, String> {
    let mut f = Fields::new(stss, "stss");
    f.version()?;
    let n = f.count(4)?;
    let mut sync = (0..n).map(|_| f.u32()).collect::<Result<Vec<_>, _>>()?;
    sync.sort_unstable();
    Ok(sync)
}

/// How many media ticks to subtract from composition times so that the presentation starts at 0:
/// the first non-empty edit's media time, less the empty edits before it (movie ticks).
fn presentation_shift(elst: &[u8], movie_timescale: u32, timescale: u32) -> Result<i64, String> {
    let mut f = Fields::new(elst, "elst");
    let wide = f.version()? == 1;
    let n = f.count(if wide { 20 } else { 12 })?;
    let mut empty = 0i128;
    for _ in 0..n {
        let (duration, media_time) = if wide {
            (i128::from(f.u64()?), i128::from(f.u64()? as i64))
        } else {
            (i128::from(f.u32()?), i128::from(f.u32()? as i32))
        };
        f.u32()?;
        if media_time == -1 {
            empty += duration;
        } else {
            let shift = media_time - empty * i128::from(timescale) / i128::from(movie_timescale);
            return i64::try_from(shift).map_err(|_| "the edit list's times overflow".to_string());
        }
    }
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn full_box(kind: &[u8; 4], version: u8, body: &[u8]) -> Vec<u8> {
        let mut out = ((body.len() + 12) as u32).to_be_bytes().to_vec();
        out.extend_from_slice(kind);
        out.extend_from_slice(&[version, 0, 0, 0]);
        out.extend_from_slice(body);
        out
    }

    fn words(values: &[u32]) -> Vec<u8> {
        values.iter().flat_map(|v| v.to_be_bytes()).collect()
    }

    #[test]
    fn chunks_and_runs_place_every_sample() {
        // Two runs: chunks 1-2 hold two samples each, chunk 3 holds one.
        let stsc = full_box(b"stsc", 0, &words(&[2, 1, 2, 1, 3, 1, 1]));
        let offsets = sample_offsets(&stsc[8..], &[100, 200, 300], &[10, 20, 30, 40, 50]).unwrap();
        assert_eq!(offsets, [100, 110, 200, 230, 300]);
        let e = sample_offsets(&stsc[8..], &[100, 200, 300], &[10, 20, 30, 40, 50, 60]).unwrap_err();
        assert!(e.contains("the chunks hold 5 samples; `stsz` has 6"), "{e}");
    }

    #[test]
    fn composition_offsets_and_the_edit_list_give_presentation_times() {
        // Frames 0, 3, 1, 2 in decode order (I P B B), 512 ticks apart; the offsets reorder them.
        let stts = full_box(b"stts", 0, &words(&[1, 4, 512]));
        let ctts = full_box(b"ctts", 0, &words(&[3, 1, 1024, 1, 2048, 2, 512]));
        let times = decode_times(&stts[8..], 4).unwrap();
        let offsets = composition_offsets(&ctts[8..], 4).unwrap();
        // The edit list starts the presentation at media time 1024 (the first frame's).
        let elst = full_box(b"elst", 0, &words(&[1, 1000, 1024, 0x10000]));
        let shift = presentation_shift(&elst[8..], 1000, 10240).unwrap();
        let shown: Vec<i64> = (0..4).map(|i| times[i] + offsets[i] - shift).collect();
        assert_eq!(shown, [0, 1536, 512, 1024]);
        // An empty edit of 0.1 s first delays the presentation by 1024 ticks.
        let elst = full_box(b"elst", 0, &words(&[2, 100, u32::MAX, 0x10000, 1000, 0, 0x10000]));
        assert_eq!(presentation_shift(&elst[8..], 1000, 10240).unwrap(), -1024);
    }

    #[test]
    fn hostile_sizes_and_counts_are_errors_not_hangs_or_huge_allocations() {
        // A top-level box whose 64-bit size would wrap the file position back to its start.
        let mut bytes = vec![0, 0, 0, 8, b'f', b't', b'y', b'p'];
        bytes.extend_from_slice(&[0, 0, 0, 1, b'f', b'r', b'e', b'e']);
        bytes.extend_from_slice(&(u64::MAX - 7).to_be_bytes());
        let mut file = tempfile::tempfile().unwrap();
        std::io::Write::write_all(&mut file, &bytes).unwrap();
        let e = top_level_box(&mut file, bytes.len() as u64, b"moov").unwrap_err();
        assert!(e.contains("`free` at byte 8 overruns the file"), "{e}");
        // Four billion samples of one size in a file of a thousand bytes.
        let stsz = full_box(b"stsz", 0, &words(&[100, u32::MAX]));
        let e = sample_sizes(&stsz[8..], 1000).unwrap_err();
        assert!(e.contains("more than the file holds"), "{e}");
        // A composition run longer than the track: only the track's samples are kept.
        let ctts = full_box(b"ctts", 0, &words(&[1, u32::MAX, (-512i32) as u32]));
        assert_eq!(composition_offsets(&ctts[8..], 3).unwrap(), [-512; 3]);
        // Sample-to-chunk runs must move forward.
        let stsc = full_box(b"stsc", 0, &words(&[2, 3, 1, 1, 2, 1, 1]));
        let e = sample_offsets(&stsc[8..], &[0, 10, 20], &[1, 1, 1]).unwrap_err();
        assert!(e.contains("out of order: chunk 2 after chunk 3"), "{e}");
        // A 64-bit edit whose media time cannot be a presentation shift.
        let mut elst = full_box(b"elst", 1, &words(&[2]));
        elst.extend_from_slice(&u64::MAX.to_be_bytes());
        elst.extend_from_slice(&u64::MAX.to_be_bytes());
        elst.extend_from_slice(&words(&[0x10000]));
        elst.extend_from_slice(&u64::MAX.to_be_bytes());
        elst.extend_from_slice(&[0x7f, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff]);
        elst.extend_from_slice(&words(&[0x10000]));
        let e = presentation_shift(&elst[8..], 1, u32::MAX).unwrap_err();
        assert!(e.contains("overflow"), "{e}");
    }

    #[test]
    fn short_and_overrunning_boxes_are_errors() {
        let e = boxes(&[0, 0, 0, 40, b'm', b'o', b'o', b'v', 0, 0]).err().unwrap();
        assert!(e.contains("`moov` overruns its parent"), "{e}");
        let stsz = full_box(b"stsz", 0, &words(&[0, 1000]));
        let e = sample_sizes(&stsz[8..], u64::MAX).unwrap_err();
        assert!(e.contains("declares 1000 entries"), "{e}");
    }
}
