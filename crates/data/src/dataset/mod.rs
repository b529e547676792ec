//! Dataset format v2: a directory of JSON metadata, PNG frames, 16-bit PNG depth images and
//! bit-packed occupancy shards. The format is specified in `docs/dataset-format.md`; this module
//! writes version 2 and reads, and validates, versions 1 (no depth) and 2.
//!
//! ```text
//! DIR/manifest.json                    format, version, grid, cameras, counts, splits (written last)
//! DIR/episodes.jsonl                   one EpisodeRecord per line
//! DIR/qa.jsonl                         one QaRecord per line
//! DIR/frames/<key>/<step>_<camera>.png RGB frames
//! DIR/depth/<key>/<step>_<camera>.png  depth, 16-bit grey, millimetres (version 2)
//! DIR/occupancy/index.bin              per sample: shard, CRC-32, byte offset
//! DIR/occupancy/shard-<k>.bin          bit-packed grids back to back
//! ```

mod depth;
mod error;
mod fingerprint;
mod manifest;
mod reader;
mod records;
mod shard;
mod validate;
mod writer;

pub use depth::{DEPTH_DIR, NO_SURFACE_MM, metres_to_millimetres, millimetres_to_metres};
pub use error::{DatasetError, Location};
pub use fingerprint::Fingerprint;
pub use manifest::{
    Counts, DEPTH_VERSION, FORMAT_NAME, FORMAT_VERSION, Generator, Manifest, OccupancyFiles, PoseSource,
    READABLE_VERSIONS, SplitCounts,
};
pub use reader::{Dataset, RecordReader};
pub use records::{EpisodeRecord, QaKind, QaRecord, Record, RecordRules, StepRecord, TaskKind};
pub use validate::validate;
pub use writer::{DatasetSpec, DatasetWriter};

/// File names inside a dataset directory.
pub const MANIFEST_FILE: &str = "manifest.json";
pub const EPISODES_FILE: &str = "episodes.jsonl";
pub const QA_FILE: &str = "qa.jsonl";
pub const FRAMES_DIR: &str = "frames";
pub const OCCUPANCY_INDEX_FILE: &str = "occupancy/index.bin";
