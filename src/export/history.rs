//! A job's history frames (`frames.parquet`, see [`crate::store::frames`]) as a ParaView time
//! series: `history/frame-<k>.vtp` per frame and `<id>-history-<state>.pvd` per exported state,
//! listing the frames of pouring and settling and, for a relaxation target, those of its ramp
//! and relaxation after them (their times increase: a target restarts at the pre state's time).
//!
//! Each frame file holds one polygon per particle (its body-frame corners placed at the frame's
//! position and orientation) with cell arrays `id`, `fixed`, `velocity` (m/s), `speed` (m/s),
//! `omega` (rad/s) and `theta` (rad).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use arrow::array::{Array, AsArray, RecordBatch};
use arrow::datatypes::{Float64Type, UInt32Type, UInt64Type};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

use super::pvd::{write_collection, PvdEntry};
use super::vtk::{CellKind, PolyData};
use super::ExportError;
use crate::math::{hypot, sin_cos_fast};
use crate::store::frames::frames_schema;
use crate::store::table::validate_schema;
use crate::store::{StoreError, FRAMES_FILE};
use crate::study::analyze::REFERENCE_STATE;

/// Folder of the frame files in the export directory.
pub const HISTORY_DIR: &str = "history";

/// One frame's rows.
#[derive(Debug, Default)]
struct FrameRows {
    frame: u32,
    state: String,
    time: f64,
    id: Vec<u32>,
    fixed: Vec<bool>,
    x: Vec<f64>,
    y: Vec<f64>,
    theta: Vec<f64>,
    vx: Vec<f64>,
    vy: Vec<f64>,
    omega: Vec<f64>,
}

/// Writes the history of the job in `job_dir` for the exported `states` into `out_dir`, if
/// the job recorded frames. Returns the collections written and the number of frame files.
pub fn export_history(
    job_dir: &Path,
    out_dir: &Path,
    id: &str,
    states: &[String],
) -> Result<(Vec<PathBuf>, usize), ExportError> {
    let path = job_dir.join(FRAMES_FILE);
    if !path.is_file() {
        return Ok((Vec::new(), 0));
    }
    let wanted = |state: &str| state == REFERENCE_STATE || states.iter().any(|s| s == state);
    let dir = out_dir.join(HISTORY_DIR);
    std::fs::create_dir_all(&dir).map_err(|source| ExportError::Io {
        op: "creating",
        path: dir.clone(),
        source,
    })?;

    let file = std::fs::File::open(&path).map_err(|source| ExportError::Io {
        op: "opening",
        path: path.clone(),
        source,
    })?;
    let pq = |e| ExportError::Store(StoreError::Parquet { path: path.clone(), source: e });
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(pq)?;
    validate_schema(&path, builder.schema(), &frames_schema())?;
    let reader = builder.with_batch_size(64 * 1024).build().map_err(pq)?;

    let mut corners: BTreeMap<u32, Vec<[f64; 2]>> = BTreeMap::new();
    // (state, time, file) of every frame written, in file order.
    let mut written: Vec<(String, f64, String)> = Vec::new();
    let mut current: Option<FrameRows> = None;
    for batch in reader {
        let batch = batch
            .map_err(|e| ExportError::Store(StoreError::Arrow { path: path.clone(), source: e }))?;
        let b = Rows::new(&batch, &path)?;
        for r in 0..batch.num_rows() {
            let (x, y) = (b.corners_x.value(r), b.corners_y.value(r));
            let (x, y) = (x.as_primitive::<Float64Type>(), y.as_primitive::<Float64Type>());
            if !x.is_empty() {
                let c = x.values().iter().zip(y.values().iter()).map(|(&a, &b)| [a, b]).collect();
                corners.insert(b.id[r], c);
            }
            let frame = b.frame[r];
            if current.as_ref().is_some_and(|c| c.frame != frame) {
                let done = current.take().expect("checked");
                if let Some(entry) = write_frame(&dir, &done, &corners, &wanted)? {
                    written.push(entry);
                }
            }
            let rows = current.get_or_insert_with(|| FrameRows {
                frame,
                state: b.state.value(r).to_owned(),
                time: b.time[r],
                ..FrameRows::default()
            });
            rows.id.push(b.id[r]);
            rows.fixed.push(b.fixed.value(r));
            rows.x.push(b.x[r]);
            rows.y.push(b.y[r]);
            rows.theta.push(b.theta[r]);
            rows.vx.push(b.vx[r]);
            rows.vy.push(b.vy[r]);
            rows.omega.push(b.omega[r]);
        }
    }
    if let Some(done) = current.take() {
        if let Some(entry) = write_frame(&dir, &done, &corners, &wanted)? {
            written.push(entry);
        }
    }

    let mut collections = Vec::new();
    for state in states {
        let entries: Vec<PvdEntry> = written
            .iter()
            .filter(|(s, _, _)| s == REFERENCE_STATE)
            .chain(written.iter().filter(|(s, _, _)| s == state && s != REFERENCE_STATE))
            .map(|(_, time, file)| PvdEntry {
                timestep: *time,
                part: 0,
                name: "particles".into(),
                file: file.clone(),
            })
            .collect();
        if entries.is_empty() {
            continue;
        }
        let pvd = out_dir.join(format!("{id}-history-{state}.pvd"));
        write_collection(&pvd, &entries)?;
        collections.push(pvd);
    }
    Ok((collections, written.len()))
}

/// Writes one frame if its state is wanted; returns (state, time, file relative to the
/// export directory).
fn write_frame(
    dir: &Path,
    rows: &FrameRows,
    corners: &BTreeMap<u32, Vec<[f64; 2]>>,
    wanted: &dyn Fn(&str) -> bool,
) -> Result<Option<(String, f64, String)>, ExportError> {
    if !wanted(&rows.state) {
        return Ok(None);
    }
    let name = format!("frame-{:06}.vtp", rows.frame);
    let path = dir.join(&name);
    let mut vtp = PolyData::new(CellKind::Polys);
    for k in 0..rows.id.len() {
        let shape = corners.get(&rows.id[k]).ok_or_else(|| ExportError::Inconsistent {
            path: path.clone(),
            problem: format!("particle {} has no corners in the history", rows.id[k]),
        })?;
        let (sin, cos) = sin_cos_fast(rows.theta[k]);
        let cell: Vec<u64> = shape
            .iter()
            .map(|c| {
                vtp.push_point(
                    rows.x[k] + cos * c[0] - sin * c[1],
                    rows.y[k] + sin * c[0] + cos * c[1],
                )
            })
            .collect();
        vtp.push_cell(&cell);
    }
    let speed: Vec<f64> = rows.vx.iter().zip(&rows.vy).map(|(a, b)| hypot(*a, *b)).collect();
    vtp.cell_scalars("id", rows.id.clone());
    vtp.cell_scalars("fixed", rows.fixed.iter().map(|&f| u8::from(f)).collect::<Vec<u8>>());
    vtp.cell_vectors("velocity", &rows.vx, &rows.vy);
    vtp.cell_scalars("speed", speed);
    vtp.cell_scalars("omega", rows.omega.clone());
    vtp.cell_scalars("theta", rows.theta.clone());
    vtp.write(&path)?;
    Ok(Some((rows.state.clone(), rows.time, format!("{HISTORY_DIR}/{name}"))))
}

/// The columns of one batch of `frames.parquet`.
struct Rows<'a> {
    frame: &'a [u32],
    state: &'a arrow::array::StringArray,
    time: &'a [f64],
    id: &'a [u32],
    fixed: &'a arrow::array::BooleanArray,
    x: &'a [f64],
    y: &'a [f64],
    theta: &'a [f64],
    vx: &'a [f64],
    vy: &'a [f64],
    omega: &'a [f64],
    corners_x: &'a arrow::array::ListArray,
    corners_y: &'a arrow::array::ListArray,
}

impl<'a> Rows<'a> {
    fn new(batch: &'a RecordBatch, path: &Path) -> Result<Self, ExportError> {
        let bad = |name: &str| ExportError::Inconsistent {
            path: path.to_owned(),
            problem: format!("column `{name}` is missing or of another type"),
        };
        let col = |name: &str| batch.column_by_name(name).ok_or_else(|| bad(name));
        let f64s = |name: &str| -> Result<&'a [f64], ExportError> {
            let c: &'a dyn Array = batch.column_by_name(name).ok_or_else(|| bad(name))?.as_ref();
            Ok(c.as_primitive_opt::<Float64Type>().ok_or_else(|| bad(name))?.values().as_ref())
        };
        let u32s = |name: &str| -> Result<&'a [u32], ExportError> {
            let c: &'a dyn Array = batch.column_by_name(name).ok_or_else(|| bad(name))?.as_ref();
            Ok(c.as_primitive_opt::<UInt32Type>().ok_or_else(|| bad(name))?.values().as_ref())
        };
        let list = |name: &str| -> Result<&'a arrow::array::ListArray, ExportError> {
            let c: &'a dyn Array = batch.column_by_name(name).ok_or_else(|| bad(name))?.as_ref();
            c.as_list_opt::<i32>().ok_or_else(|| bad(name))
        };
        let _ = col("step")?.as_primitive_opt::<UInt64Type>().ok_or_else(|| bad("step"))?;
        Ok(Rows {
            frame: u32s("frame")?,
            state: col("state")?.as_string_opt::<i32>().ok_or_else(|| bad("state"))?,
            time: f64s("time")?,
            id: u32s("id")?,
            fixed: col("fixed")?.as_boolean_opt().ok_or_else(|| bad("fixed"))?,
            x: f64s("x")?,
            y: f64s("y")?,
            theta: f64s("theta")?,
            vx: f64s("vx")?,
            vy: f64s("vy")?,
            omega: f64s("omega")?,
            corners_x: list("corners_x")?,
            corners_y: list("corners_y")?,
        })
    }
}
