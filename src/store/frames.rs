//! A job's history frames on disk: `frames.parquet`, one row per particle per frame.
//!
//! # Columns (rows by frame, then particle id)
//!
//! `frame` (uint32, 0, 1, 2, … in the order the job took them), `state` (string: the state the
//! frame leads to, `pre` while pouring and settling, the target's name while ramping and
//! relaxing), `phase` (string: pouring, settling, ramping, relaxing), `step` (uint64), `time`
//! (float64, s), `gravity` (float64, m/s²), `id` (uint32), `fixed` (bool), `x`, `y` (m),
//! `theta` (rad, unwrapped), `vx`, `vy` (m/s), `omega` (rad/s), and `corners_x`, `corners_y`
//! (list<float64>, m): the polygon's corners in its body frame (world corner = (x, y) +
//! R(θ)·corner), given on the particle's first row in the file and empty on its later rows
//! (a particle's shape never changes). A relaxation target's frames restart at the pre
//! state's time; `state` tells the segments apart.
//!
//! # Crash safety
//!
//! While the job runs, frames go to parts in the hidden folder `.frames/`
//! (`part-<segment>-<step>.parquet`, named by their first frame's position, each written
//! atomically). The job flushes its buffered frames into a new part before every checkpoint,
//! so the parts always hold every frame before the newest checkpoint's position. A resumed job
//! deletes the parts at or after its checkpoint's position and takes those frames again. At
//! the end the parts are merged, in fixed batches of rows, into `frames.parquet` (written
//! atomically; its bytes do not depend on how the job was interrupted), and `.frames/` is
//! removed. A `frames.parquet` therefore only exists complete.

use std::collections::BTreeMap;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{
    ArrayRef, BooleanArray, Float64Array, ListArray, RecordBatch, StringArray, UInt32Array,
    UInt64Array,
};
use arrow::buffer::OffsetBuffer;
use arrow::datatypes::Schema;
use parquet::arrow::ArrowWriter;

use super::atomic::sync_dir;
use super::atomic::write_atomic_with;
use super::schema::{keys, list_item_field, SCHEMA_VERSION};
use super::table::{read_table, write_batches_atomic, writer_properties};
use super::{Result, StoreError};
use crate::protocol::{Frame, FramePosition};

pub use super::schema::{frames_schema, FRAMES_FILE};
/// Folder of the parts while the job runs.
pub const FRAME_PARTS_DIR: &str = ".frames";

/// Buffered rows above which frames are written to a part before the next checkpoint.
const FLUSH_ROWS: usize = 256 * 1024;
/// Rows per batch of the merged file (the row-group size, so that its bytes depend on the
/// rows only).
const MERGE_ROWS: usize = super::table::MAX_ROW_GROUP_ROWS;

/// Part metadata: the frame index after the part's last frame.
const NEXT_FRAME_KEY: &str = "sandpile.frames_next";
/// Part metadata: the largest particle id in the file so far (empty if none).
const MAX_ID_KEY: &str = "sandpile.frames_max_id";
/// Part metadata: `segment:step` of the part's last frame.
const LAST_KEY: &str = "sandpile.frames_last";

/// Frame rows not yet written, column by column.
#[derive(Debug, Default)]
struct Pending {
    frame: Vec<u32>,
    state: Vec<String>,
    phase: Vec<String>,
    step: Vec<u64>,
    time: Vec<f64>,
    gravity: Vec<f64>,
    id: Vec<u32>,
    fixed: Vec<bool>,
    x: Vec<f64>,
    y: Vec<f64>,
    theta: Vec<f64>,
    vx: Vec<f64>,
    vy: Vec<f64>,
    omega: Vec<f64>,
    corner_offsets: Vec<i32>,
    corners_x: Vec<f64>,
    corners_y: Vec<f64>,
    /// Position of the first and last buffered frame.
    first: Option<FramePosition>,
    last: Option<FramePosition>,
}

impl Pending {
    fn rows(&self) -> usize {
        self.id.len()
    }

    fn batch(&self, path: &Path) -> Result<RecordBatch> {
        let f64s = |v: &[f64]| Arc::new(Float64Array::from(v.to_vec())) as ArrayRef;
        let mut offsets = vec![0i32];
        offsets.extend_from_slice(&self.corner_offsets);
        let offsets = OffsetBuffer::new(offsets.into());
        let list = |values: &[f64]| -> Result<ArrayRef> {
            let array = ListArray::try_new(
                list_item_field(),
                offsets.clone(),
                Arc::new(Float64Array::from(values.to_vec())),
                None,
            )
            .map_err(|e| StoreError::arrow(path, e))?;
            Ok(Arc::new(array))
        };
        let columns: Vec<ArrayRef> = vec![
            Arc::new(UInt32Array::from(self.frame.clone())),
            Arc::new(StringArray::from_iter_values(&self.state)),
            Arc::new(StringArray::from_iter_values(&self.phase)),
            Arc::new(UInt64Array::from(self.step.clone())),
            f64s(&self.time),
            f64s(&self.gravity),
            Arc::new(UInt32Array::from(self.id.clone())),
            Arc::new(BooleanArray::from(self.fixed.clone())),
            f64s(&self.x),
            f64s(&self.y),
            f64s(&self.theta),
            f64s(&self.vx),
            f64s(&self.vy),
            f64s(&self.omega),
            list(&self.corners_x)?,
            list(&self.corners_y)?,
        ];
        RecordBatch::try_new(frames_schema(), columns).map_err(|e| StoreError::arrow(path, e))
    }
}

fn part_name(p: FramePosition) -> String {
    format!("part-{:010}-{:020}.parquet", p.segment, p.step)
}

fn parse_part_name(name: &str) -> Option<FramePosition> {
    let rest = name.strip_prefix("part-")?.strip_suffix(".parquet")?;
    let (segment, step) = rest.split_once('-')?;
    Some(FramePosition { segment: segment.parse().ok()?, step: step.parse().ok()? })
}

fn parse_position(text: &str) -> Option<FramePosition> {
    let (segment, step) = text.split_once(':')?;
    Some(FramePosition { segment: segment.parse().ok()?, step: step.parse().ok()? })
}

/// Records a job's history frames in its directory (see the module documentation).
#[derive(Debug)]
pub struct FrameRecorder {
    job_dir: PathBuf,
    /// Provenance written into every part and the merged file.
    metadata: BTreeMap<String, String>,
    pending: Pending,
    next_frame: u32,
    /// Largest particle id whose corners are stored.
    max_id: Option<u32>,
}

impl FrameRecorder {
    /// Prepares recording in `job_dir` for a job (re)starting at `from`: parts at or after
    /// `from` are deleted, and a stale `frames.parquet` too unless the job is over. `metadata`
    /// (job id, parameters, …) goes into every file.
    pub fn begin(
        job_dir: &Path,
        from: FramePosition,
        mut metadata: BTreeMap<String, String>,
    ) -> Result<Self> {
        metadata.insert(keys::SCHEMA_VERSION.into(), SCHEMA_VERSION.to_string());
        metadata.insert(keys::TABLE.into(), "frames".into());
        let parts_dir = job_dir.join(FRAME_PARTS_DIR);
        let merged = job_dir.join(FRAMES_FILE);
        if from != FramePosition::END && merged.exists() {
            std::fs::remove_file(&merged).map_err(|e| StoreError::io("removing", &merged, e))?;
        }
        let mut recorder = FrameRecorder {
            job_dir: job_dir.to_owned(),
            metadata,
            pending: Pending::default(),
            next_frame: 0,
            max_id: None,
        };
        let mut kept = None;
        for (position, path) in recorder.parts()? {
            if position >= from {
                std::fs::remove_file(&path).map_err(|e| StoreError::io("removing", &path, e))?;
            } else {
                kept = Some(path);
            }
        }
        if parts_dir.is_dir() {
            sync_dir(&parts_dir)?;
        }
        if let Some(path) = kept {
            let meta = read_part_metadata(&path)?;
            let get = |key: &str| {
                meta.get(key).ok_or_else(|| StoreError::metadata(&path, key, "missing"))
            };
            let last = get(LAST_KEY)?;
            let last = parse_position(last).ok_or_else(|| {
                StoreError::metadata(&path, LAST_KEY, format!("not segment:step: {last:?}"))
            })?;
            if last >= from {
                return Err(StoreError::inconsistent(
                    &path,
                    format!(
                        "this part of the history ends at {last:?}, after the checkpoint the \
                         job resumes from ({from:?}); remove {} to record the frames anew",
                        parts_dir.display()
                    ),
                ));
            }
            let next = get(NEXT_FRAME_KEY)?;
            recorder.next_frame = next.parse().map_err(|_| {
                StoreError::metadata(&path, NEXT_FRAME_KEY, format!("not an integer: {next:?}"))
            })?;
            let max_id = get(MAX_ID_KEY)?;
            recorder.max_id = match max_id.as_str() {
                "" => None,
                text => Some(text.parse().map_err(|_| {
                    StoreError::metadata(&path, MAX_ID_KEY, format!("not an id: {text:?}"))
                })?),
            };
        }
        Ok(recorder)
    }

    /// The stored parts, in position order.
    fn parts(&self) -> Result<Vec<(FramePosition, PathBuf)>> {
        let dir = self.job_dir.join(FRAME_PARTS_DIR);
        if !dir.is_dir() {
            return Ok(Vec::new());
        }
        let entries = std::fs::read_dir(&dir).map_err(|e| StoreError::io("listing", &dir, e))?;
        let mut parts = Vec::new();
        for entry in entries {
            let entry = entry.map_err(|e| StoreError::io("listing", &dir, e))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            if let Some(position) = parse_part_name(&name) {
                parts.push((position, entry.path()));
            } else if super::atomic::is_temporary_name(&name) {
                // A temporary of a killed writer.
                let path = entry.path();
                std::fs::remove_file(&path).map_err(|e| StoreError::io("removing", &path, e))?;
            }
        }
        parts.sort();
        Ok(parts)
    }

    /// Buffers a frame (writing a part when the buffer is large).
    pub fn push(&mut self, frame: &Frame<'_>) -> Result<()> {
        let p = frame.particles;
        let pending = &mut self.pending;
        let inv_dt = 1.0 / frame.gear_dt;
        let phase = frame.phase.to_string();
        for k in 0..p.len() {
            let (q, v) = (p.gear[0][k], p.gear[1][k]);
            pending.frame.push(self.next_frame);
            pending.state.push(frame.state.to_owned());
            pending.phase.push(phase.clone());
            pending.step.push(frame.position.step);
            pending.time.push(frame.time);
            pending.gravity.push(frame.gravity);
            pending.id.push(p.id[k]);
            pending.fixed.push(p.fixed[k]);
            pending.x.push(q[0]);
            pending.y.push(q[1]);
            pending.theta.push(q[2]);
            pending.vx.push(v[0] * inv_dt);
            pending.vy.push(v[1] * inv_dt);
            pending.omega.push(v[2] * inv_dt);
            if self.max_id.is_none_or(|m| p.id[k] > m) {
                for c in p.local_vertices_of(k) {
                    pending.corners_x.push(c[0]);
                    pending.corners_y.push(c[1]);
                }
                self.max_id = Some(p.id[k]);
            }
            pending.corner_offsets.push(pending.corners_x.len() as i32);
        }
        pending.first.get_or_insert(frame.position);
        pending.last = Some(frame.position);
        self.next_frame += 1;
        if self.pending.rows() >= FLUSH_ROWS {
            self.flush()?;
        }
        Ok(())
    }

    /// Writes the buffered frames as a new part (nothing if none are buffered).
    pub fn flush(&mut self) -> Result<()> {
        let (Some(first), Some(last)) = (self.pending.first, self.pending.last) else {
            return Ok(());
        };
        let dir = self.job_dir.join(FRAME_PARTS_DIR);
        std::fs::create_dir_all(&dir).map_err(|e| StoreError::io("creating", &dir, e))?;
        let path = dir.join(part_name(first));
        let batch = self.pending.batch(&path)?;
        let mut metadata = self.metadata.clone();
        metadata.insert(NEXT_FRAME_KEY.into(), self.next_frame.to_string());
        metadata.insert(MAX_ID_KEY.into(), self.max_id.map_or(String::new(), |m| m.to_string()));
        metadata.insert(LAST_KEY.into(), format!("{}:{}", last.segment, last.step));
        write_batches_atomic(&path, &frames_schema(), &[batch], &metadata)?;
        self.pending = Pending::default();
        Ok(())
    }

    /// Writes the buffered frames, merges every part into `frames.parquet` and removes the
    /// parts. A finished job resumed again finds no parts and keeps its `frames.parquet`.
    pub fn finish(&mut self) -> Result<()> {
        self.flush()?;
        let parts = self.parts()?;
        let merged = self.job_dir.join(FRAMES_FILE);
        if parts.is_empty() && merged.exists() {
            return Ok(());
        }
        let mut metadata = self.metadata.clone();
        metadata.insert(NEXT_FRAME_KEY.into(), self.next_frame.to_string());
        let schema =
            Arc::new(Schema::new_with_metadata(frames_schema().fields().clone(), metadata.clone()));
        // Streamed: parts are read one at a time and re-cut into batches of MERGE_ROWS rows.
        write_atomic_with(&merged, |file| -> Result<()> {
            let pq = |e| StoreError::parquet(&merged, e);
            let out = BufWriter::new(file);
            let props = writer_properties(&metadata);
            let mut writer = ArrowWriter::try_new(out, schema.clone(), Some(props)).map_err(pq)?;
            let mut buffer: Vec<RecordBatch> = Vec::new();
            let mut buffered = 0;
            let emit =
                |buffer: &mut Vec<RecordBatch>,
                 writer: &mut ArrowWriter<BufWriter<&mut std::fs::File>>| {
                    let batch = arrow::compute::concat_batches(&schema, buffer.iter())
                        .map_err(|e| StoreError::arrow(&merged, e))?;
                    buffer.clear();
                    writer.write(&batch).map_err(pq)
                };
            for (_, path) in &parts {
                let table = read_table(path)?;
                let batch = RecordBatch::try_new(schema.clone(), table.batch.columns().to_vec())
                    .map_err(|e| StoreError::arrow(path, e))?;
                let mut offset = 0;
                while offset < batch.num_rows() {
                    let take = (MERGE_ROWS - buffered).min(batch.num_rows() - offset);
                    buffer.push(batch.slice(offset, take));
                    buffered += take;
                    offset += take;
                    if buffered == MERGE_ROWS {
                        emit(&mut buffer, &mut writer)?;
                        buffered = 0;
                    }
                }
            }
            if buffered > 0 {
                emit(&mut buffer, &mut writer)?;
            }
            let mut out = writer.into_inner().map_err(pq)?;
            out.flush().map_err(|e| StoreError::io("writing", &merged, e))
        })?;
        let dir = self.job_dir.join(FRAME_PARTS_DIR);
        if dir.is_dir() {
            std::fs::remove_dir_all(&dir).map_err(|e| StoreError::io("removing", &dir, e))?;
            sync_dir(&self.job_dir)?;
        }
        Ok(())
    }
}

/// File key-value metadata of a Parquet file, without reading its rows.
fn read_part_metadata(path: &Path) -> Result<BTreeMap<String, String>> {
    let file = super::table::open(path)?;
    let reader = parquet::file::serialized_reader::SerializedFileReader::new(file)
        .map_err(|e| StoreError::parquet(path, e))?;
    use parquet::file::reader::FileReader;
    let kv = reader.metadata().file_metadata().key_value_metadata().cloned().unwrap_or_default();
    Ok(kv.into_iter().filter_map(|kv| Some((kv.key, kv.value?))).collect())
}

/// The frames of a job, read back: one batch (rows by frame, then id) and the metadata.
pub fn read_frames(path: &Path) -> Result<(RecordBatch, BTreeMap<String, String>)> {
    let table = super::table::read_table_checked(path, &frames_schema())?;
    Ok((table.batch, table.metadata))
}
