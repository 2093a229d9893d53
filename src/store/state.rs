//! A recorded state on disk: `particles.parquet` + `contacts.parquet` in one directory.
//!
//! # Metadata
//!
//! Both files carry the same provenance keys (see [`super::schema::keys`]): `sandpile.state`,
//! `sandpile.time`, `sandpile.gravity`, `sandpile.params` (JSON), `sandpile.code_version`,
//! `sandpile.schema_version`, every caller extra as given, plus `sandpile.table`
//! (`particles`/`contacts`). `contacts.parquet` adds `sandpile.particles_blake3`, the BLAKE3
//! digest of the `particles.parquet` it was written with; [`read_state`] checks it, so a state
//! torn by a kill between the two atomic writes is reported, never silently mixed.
//!
//! # Exact floats
//!
//! Column values are stored as IEEE-754 doubles and round-trip bit for bit. The two floats in
//! metadata (`sandpile.time`, `sandpile.gravity`) are written as Rust's shortest round-trip
//! decimal (`{:?}`: `0.1`, `2.5e-6`, `-0.0`, `inf`), which parses back (Rust `str::parse`,
//! Python `float`) to the identical bits; the writer checks this. NaN is refused: its payload
//! cannot survive text, and a NaN time or gravity is a bug upstream.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{
    ArrayRef, AsArray, BooleanArray, Float64Array, ListArray, RecordBatch, UInt32Array,
};
use arrow::buffer::OffsetBuffer;
use arrow::datatypes::{Field, Float64Type, Schema};

use super::atomic::write_atomic;
use super::schema::{self, keys, ColumnSpec, SCHEMA_VERSION};
use super::table::{
    self, column, encode_parquet, read_f64, read_u32, type_error, write_batches_atomic,
};
use super::{Result, StoreError};
use crate::model::snapshot::{ContactTable, ParticleTable, StateSnapshot};

pub use super::schema::{CONTACTS_FILE, PARTICLES_FILE};

/// Provenance of a recorded state, stored as Parquet metadata of both of its files.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StateMeta {
    /// Name of the state ("pre", "post", …).
    pub state: String,
    /// Simulated time in s; must equal the snapshot's bit for bit.
    pub time: f64,
    /// Gravity magnitude in m/s²; must equal the snapshot's bit for bit.
    pub gravity: f64,
    /// The job's resolved parameters as JSON.
    pub params_json: String,
    /// Version of the code that produced the state.
    pub code_version: String,
    /// Further keys (job id, seed, …), written as given. Must not use a reserved key.
    pub extra: BTreeMap<String, String>,
}

impl StateMeta {
    /// Metadata for `snap`, taking time and gravity from it.
    pub fn for_snapshot(
        state: impl Into<String>,
        snap: &StateSnapshot,
        params_json: impl Into<String>,
        code_version: impl Into<String>,
    ) -> Self {
        StateMeta {
            state: state.into(),
            time: snap.time,
            gravity: snap.gravity,
            params_json: params_json.into(),
            code_version: code_version.into(),
            extra: BTreeMap::new(),
        }
    }

    /// Keys written by sandpile itself; an extra may not use them.
    const RESERVED: [&'static str; 8] = [
        keys::STATE,
        keys::TIME,
        keys::GRAVITY,
        keys::PARAMS,
        keys::CODE_VERSION,
        keys::SCHEMA_VERSION,
        keys::TABLE,
        keys::PARTICLES_BLAKE3,
    ];

    /// The provenance keys common to both files.
    fn to_metadata(&self, dir: &Path) -> Result<BTreeMap<String, String>> {
        let mut map = BTreeMap::new();
        for (k, v) in &self.extra {
            if Self::RESERVED.contains(&k.as_str()) {
                return Err(StoreError::metadata(dir, k, "extra key collides with a reserved key"));
            }
            map.insert(k.clone(), v.clone());
        }
        map.insert(keys::STATE.into(), self.state.clone());
        map.insert(keys::TIME.into(), format_exact(dir, keys::TIME, self.time)?);
        map.insert(keys::GRAVITY.into(), format_exact(dir, keys::GRAVITY, self.gravity)?);
        map.insert(keys::PARAMS.into(), self.params_json.clone());
        map.insert(keys::CODE_VERSION.into(), self.code_version.clone());
        map.insert(keys::SCHEMA_VERSION.into(), SCHEMA_VERSION.to_string());
        Ok(map)
    }

    /// Parses the provenance of a file (`path` names it in errors).
    fn from_metadata(path: &Path, map: &BTreeMap<String, String>) -> Result<Self> {
        let get =
            |key: &str| map.get(key).ok_or_else(|| StoreError::metadata(path, key, "missing"));
        let version = get(keys::SCHEMA_VERSION)?;
        let version: u32 = version.parse().map_err(|_| {
            StoreError::metadata(path, keys::SCHEMA_VERSION, format!("not an integer: {version:?}"))
        })?;
        if version > SCHEMA_VERSION {
            return Err(StoreError::metadata(
                path,
                keys::SCHEMA_VERSION,
                format!("version {version} is newer than this build's {SCHEMA_VERSION}"),
            ));
        }
        let float = |key: &str| {
            let text = get(key)?;
            text.parse::<f64>()
                .map_err(|_| StoreError::metadata(path, key, format!("not a number: {text:?}")))
        };
        let extra = map
            .iter()
            .filter(|(k, _)| !Self::RESERVED.contains(&k.as_str()))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        Ok(StateMeta {
            state: get(keys::STATE)?.clone(),
            time: float(keys::TIME)?,
            gravity: float(keys::GRAVITY)?,
            params_json: get(keys::PARAMS)?.clone(),
            code_version: get(keys::CODE_VERSION)?.clone(),
            extra,
        })
    }
}

/// Shortest round-trip decimal of `x`, checked to parse back to the same bits.
fn format_exact(dir: &Path, key: &str, x: f64) -> Result<String> {
    if x.is_nan() {
        return Err(StoreError::metadata(dir, key, "NaN cannot be stored"));
    }
    let text = format!("{x:?}");
    match text.parse::<f64>() {
        Ok(back) if back.to_bits() == x.to_bits() => Ok(text),
        _ => Err(StoreError::metadata(dir, key, format!("{text} does not round-trip"))),
    }
}

/// A derived per-particle Float64 column appended to `particles.parquet` after the state's own
/// columns (e.g. the particle stress `sxx`, `sxy`, `syx`, `syy`); readers ignore it.
#[derive(Debug, Clone, Copy)]
pub struct ExtraColumn<'a> {
    pub name: &'a str,
    /// One value per particle row.
    pub values: &'a [f64],
    pub unit: &'a str,
    pub description: &'a str,
}

/// Writes `snap` as `dir/particles.parquet` then `dir/contacts.parquet`, each atomically.
/// `dir` must exist. `meta.time`/`meta.gravity` must equal the snapshot's (bit for bit).
pub fn write_state(dir: &Path, snap: &StateSnapshot, meta: &StateMeta) -> Result<()> {
    write_state_with_columns(dir, snap, meta, &[])
}

/// [`write_state`] with derived particle columns appended to `particles.parquet`.
pub fn write_state_with_columns(
    dir: &Path,
    snap: &StateSnapshot,
    meta: &StateMeta,
    extra: &[ExtraColumn<'_>],
) -> Result<()> {
    if meta.time.to_bits() != snap.time.to_bits() {
        return Err(StoreError::inconsistent(
            dir,
            format!("meta.time {:?} differs from snapshot time {:?}", meta.time, snap.time),
        ));
    }
    if meta.gravity.to_bits() != snap.gravity.to_bits() {
        return Err(StoreError::inconsistent(
            dir,
            format!("meta.gravity {:?} differs from snapshot {:?}", meta.gravity, snap.gravity),
        ));
    }
    let common = meta.to_metadata(dir)?;

    let particles_path = dir.join(PARTICLES_FILE);
    let batch = particles_batch(&particles_path, &snap.particles)?;
    let (particle_schema, batch) = with_extra_columns(&particles_path, batch, extra)?;
    let mut metadata = common.clone();
    metadata.insert(keys::TABLE.into(), "particles".into());
    let bytes = encode_parquet(Vec::new(), &particles_path, &particle_schema, &[batch], &metadata)?;
    let digest = blake3::hash(&bytes).to_hex().to_string();
    write_atomic(&particles_path, &bytes)?;

    let contacts_path = dir.join(CONTACTS_FILE);
    let batch = contacts_batch(&contacts_path, &snap.contacts)?;
    let mut metadata = common;
    metadata.insert(keys::TABLE.into(), "contacts".into());
    metadata.insert(keys::PARTICLES_BLAKE3.into(), digest);
    write_batches_atomic(&contacts_path, &schema::contacts_schema(), &[batch], &metadata)
}

/// Reads the state in `dir`, validating both files' columns, types and metadata, and that the
/// contacts file belongs to the particles file.
pub fn read_state(dir: &Path) -> Result<(StateSnapshot, StateMeta)> {
    read_state_with_columns(dir, &[]).map(|(snap, meta, _)| (snap, meta))
}

/// Values of the extra particle columns asked of [`read_state_with_columns`], in the order
/// asked; `None` for a column the file lacks.
pub type ExtraValues = Vec<Option<Vec<f64>>>;

/// [`read_state`], and the extra Float64 particle columns `extra` (e.g.
/// [`schema::PARTICLE_STRESS_COLUMNS`], as [`write_state_with_columns`] writes them), one value
/// per particle row; `None` for a column the file lacks.
pub fn read_state_with_columns(
    dir: &Path,
    extra: &[ColumnSpec],
) -> Result<(StateSnapshot, StateMeta, ExtraValues)> {
    let particles_path = dir.join(PARTICLES_FILE);
    let contacts_path = dir.join(CONTACTS_FILE);

    // Digest and parse through one handle: both see the same version of the file.
    let mut file = table::open(&particles_path)?;
    let mut hasher = blake3::Hasher::new();
    std::io::copy(&mut file, &mut hasher)
        .map_err(|e| StoreError::io("reading", &particles_path, e))?;
    let digest = hasher.finalize().to_hex().to_string();
    let particles = table::read_table_from(&particles_path, file)?;
    let found = particles.batch.schema();
    let present: Vec<&ColumnSpec> =
        extra.iter().filter(|c| found.column_with_name(c.name).is_some()).collect();
    let mut expected: Vec<Field> =
        schema::particles_schema().fields().iter().map(|f| f.as_ref().clone()).collect();
    expected.extend(present.iter().map(|c| c.field()));
    let particles = table::check_table(&particles_path, particles, &Schema::new(expected))?;
    let contacts = table::read_table_checked(&contacts_path, &schema::contacts_schema())?;

    check_table_key(&particles_path, &particles.metadata, "particles")?;
    check_table_key(&contacts_path, &contacts.metadata, "contacts")?;
    match contacts.metadata.get(keys::PARTICLES_BLAKE3) {
        Some(d) if *d == digest => {}
        Some(_) => {
            return Err(StoreError::inconsistent(
                &contacts_path,
                format!(
                    "written with a different {PARTICLES_FILE} (digest mismatch): the state \
                     is torn, e.g. by a kill between writing its two files"
                ),
            ))
        }
        None => {
            return Err(StoreError::metadata(&contacts_path, keys::PARTICLES_BLAKE3, "missing"))
        }
    }

    let meta = StateMeta::from_metadata(&particles_path, &particles.metadata)?;
    let provenance = |map: &BTreeMap<String, String>| {
        let mut map = map.clone();
        map.remove(keys::TABLE);
        map.remove(keys::PARTICLES_BLAKE3);
        map
    };
    let (ours, theirs) = (provenance(&particles.metadata), provenance(&contacts.metadata));
    if ours != theirs {
        let key = ours
            .iter()
            .find(|(k, v)| theirs.get(*k) != Some(*v))
            .or_else(|| theirs.iter().find(|(k, _)| !ours.contains_key(*k)))
            .map(|(k, _)| k.clone())
            .unwrap_or_default();
        return Err(StoreError::metadata(
            &contacts_path,
            key,
            format!("differs from {}", particles_path.display()),
        ));
    }

    let snap = StateSnapshot {
        time: meta.time,
        gravity: meta.gravity,
        particles: particles_from_batch(&particles_path, &particles.batch)?,
        contacts: contacts_from_batch(&contacts_path, &contacts.batch)?,
    };
    let columns = extra
        .iter()
        .map(|c| match present.iter().any(|p| p.name == c.name) {
            true => read_f64(&particles_path, &particles.batch, c.name).map(Some),
            false => Ok(None),
        })
        .collect::<Result<_>>()?;
    Ok((snap, meta, columns))
}

fn check_table_key(path: &Path, metadata: &BTreeMap<String, String>, want: &str) -> Result<()> {
    match metadata.get(keys::TABLE) {
        Some(t) if t == want => Ok(()),
        Some(t) => {
            Err(StoreError::metadata(path, keys::TABLE, format!("is {t:?}, expected {want:?}")))
        }
        None => Err(StoreError::metadata(path, keys::TABLE, "missing")),
    }
}

// ---------------------------------------------------------------------------------------------
// Snapshot → Arrow

/// Checks that every column has `n` rows.
fn check_lengths(path: &Path, n: usize, columns: &[(&str, usize)]) -> Result<()> {
    for (name, len) in columns {
        if *len != n {
            return Err(StoreError::inconsistent(
                path,
                format!("snapshot column `{name}` has {len} entries, expected {n}"),
            ));
        }
    }
    Ok(())
}

fn f64_column(values: &[f64]) -> ArrayRef {
    Arc::new(Float64Array::from(values.to_vec()))
}

/// Appends `extra` columns to a particles batch (and its schema).
fn with_extra_columns(
    path: &Path,
    batch: RecordBatch,
    extra: &[ExtraColumn<'_>],
) -> Result<(arrow::datatypes::SchemaRef, RecordBatch)> {
    let base = schema::particles_schema();
    if extra.is_empty() {
        return Ok((base, batch));
    }
    let mut fields: Vec<arrow::datatypes::FieldRef> = base.fields().iter().cloned().collect();
    let mut columns = batch.columns().to_vec();
    for c in extra {
        if c.values.len() != batch.num_rows() {
            return Err(StoreError::inconsistent(
                path,
                format!(
                    "column {} has {} values for {} particles",
                    c.name,
                    c.values.len(),
                    batch.num_rows()
                ),
            ));
        }
        if fields.iter().any(|f| f.name() == c.name) {
            return Err(StoreError::inconsistent(
                path,
                format!("column {} is already present", c.name),
            ));
        }
        fields.push(Arc::new(schema::field(
            c.name,
            arrow::datatypes::DataType::Float64,
            c.unit,
            c.description,
        )));
        columns.push(f64_column(c.values));
    }
    let schema =
        Arc::new(arrow::datatypes::Schema::new_with_metadata(fields, base.metadata().clone()));
    let batch =
        RecordBatch::try_new(schema.clone(), columns).map_err(|e| StoreError::arrow(path, e))?;
    Ok((schema, batch))
}

fn particles_batch(path: &Path, p: &ParticleTable) -> Result<RecordBatch> {
    let n = p.id.len();
    check_lengths(
        path,
        n,
        &[
            ("fixed", p.fixed.len()),
            ("x", p.x.len()),
            ("y", p.y.len()),
            ("theta", p.theta.len()),
            ("vx", p.vx.len()),
            ("vy", p.vy.len()),
            ("omega", p.omega.len()),
            ("area", p.area.len()),
            ("mass", p.mass.len()),
            ("inertia", p.inertia.len()),
        ],
    )?;
    let offsets = list_offsets(path, n, &p.vertex_offsets, p.vertices_x.len())?;
    if p.vertices_y.len() != p.vertices_x.len() {
        return Err(StoreError::inconsistent(
            path,
            format!(
                "snapshot has {} vertices_x but {} vertices_y",
                p.vertices_x.len(),
                p.vertices_y.len()
            ),
        ));
    }
    let list = |values: &[f64]| -> Result<ArrayRef> {
        let array = ListArray::try_new(
            schema::list_item_field(),
            offsets.clone(),
            Arc::new(Float64Array::from(values.to_vec())),
            None,
        )
        .map_err(|e| StoreError::arrow(path, e))?;
        Ok(Arc::new(array))
    };
    let columns: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from(p.id.clone())),
        Arc::new(BooleanArray::from(p.fixed.clone())),
        f64_column(&p.x),
        f64_column(&p.y),
        f64_column(&p.theta),
        f64_column(&p.vx),
        f64_column(&p.vy),
        f64_column(&p.omega),
        f64_column(&p.area),
        f64_column(&p.mass),
        f64_column(&p.inertia),
        list(&p.vertices_x)?,
        list(&p.vertices_y)?,
    ];
    RecordBatch::try_new(schema::particles_schema(), columns)
        .map_err(|e| StoreError::arrow(path, e))
}

/// Validates `vertex_offsets` (n + 1 entries from 0, non-decreasing, ending at `total`; an
/// empty table may also have none) and converts them to Arrow's i32 offsets.
fn list_offsets(path: &Path, n: usize, offsets: &[u32], total: usize) -> Result<OffsetBuffer<i32>> {
    let bad = |problem: String| Err(StoreError::inconsistent(path, problem));
    if n == 0 && offsets.is_empty() {
        return if total == 0 {
            Ok(OffsetBuffer::new_zeroed(0))
        } else {
            bad(format!("no particles but {total} vertices"))
        };
    }
    if offsets.len() != n + 1 {
        return bad(format!("vertex_offsets has {} entries, expected {}", offsets.len(), n + 1));
    }
    if offsets[0] != 0 || offsets.windows(2).any(|w| w[0] > w[1]) {
        return bad("vertex_offsets must start at 0 and not decrease".into());
    }
    if offsets[n] as usize != total {
        return bad(format!(
            "vertex_offsets ends at {}, but there are {total} vertices",
            offsets[n]
        ));
    }
    let converted: Vec<i32> =
        offsets
            .iter()
            .map(|&o| i32::try_from(o))
            .collect::<Result<_, _>>()
            .map_err(|_| StoreError::inconsistent(path, "more than i32::MAX vertices"))?;
    Ok(OffsetBuffer::new(converted.into()))
}

fn contacts_batch(path: &Path, c: &ContactTable) -> Result<RecordBatch> {
    let m = c.i.len();
    check_lengths(
        path,
        m,
        &[
            ("j", c.j.len()),
            ("sx", c.sx.len()),
            ("sy", c.sy.len()),
            ("nx", c.nx.len()),
            ("ny", c.ny.len()),
            ("overlap_area", c.overlap_area.len()),
            ("char_length", c.char_length.len()),
            ("fn_total", c.fn_total.len()),
            ("fn_elastic", c.fn_elastic.len()),
            ("ft", c.ft.len()),
            ("fx", c.fx.len()),
            ("fy", c.fy.len()),
            ("mu_eff", c.mu_eff.len()),
        ],
    )?;
    let columns: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from(c.i.clone())),
        Arc::new(UInt32Array::from(c.j.clone())),
        f64_column(&c.sx),
        f64_column(&c.sy),
        f64_column(&c.nx),
        f64_column(&c.ny),
        f64_column(&c.overlap_area),
        f64_column(&c.char_length),
        f64_column(&c.fn_total),
        f64_column(&c.fn_elastic),
        f64_column(&c.ft),
        f64_column(&c.fx),
        f64_column(&c.fy),
        f64_column(&c.mu_eff),
    ];
    RecordBatch::try_new(schema::contacts_schema(), columns).map_err(|e| StoreError::arrow(path, e))
}

// ---------------------------------------------------------------------------------------------
// Arrow → snapshot. The batches come from `read_table_checked`, so names and types are known
// to match; the lookups still return errors rather than panic.

fn read_bool(path: &Path, batch: &RecordBatch, name: &str) -> Result<Vec<bool>> {
    let array = column(path, batch, name)?;
    let values =
        array.as_boolean_opt().ok_or_else(|| type_error(path, name, "Boolean", array.as_ref()))?;
    Ok(values.values().iter().collect())
}

/// A `List<Float64>` column as (offsets from 0, flat values).
fn read_list_f64(path: &Path, batch: &RecordBatch, name: &str) -> Result<(Vec<u32>, Vec<f64>)> {
    let array = column(path, batch, name)?;
    let list = array
        .as_list_opt::<i32>()
        .ok_or_else(|| type_error(path, name, "List<Float64>", array.as_ref()))?;
    let values = list
        .values()
        .as_primitive_opt::<Float64Type>()
        .ok_or_else(|| type_error(path, name, "List<Float64>", array.as_ref()))?;
    let offsets = list.value_offsets();
    if offsets.is_empty() {
        return Ok((vec![0], Vec::new()));
    }
    let (first, last) = (offsets[0], offsets[offsets.len() - 1]);
    let rebased = offsets
        .iter()
        .map(|&o| u32::try_from(o - first))
        .collect::<Result<Vec<u32>, _>>()
        .map_err(|_| {
            StoreError::inconsistent(path, format!("column `{name}`: bad list offsets"))
        })?;
    let flat = values.values().get(first as usize..last as usize).ok_or_else(|| {
        StoreError::inconsistent(path, format!("column `{name}`: list offsets out of range"))
    })?;
    Ok((rebased, flat.to_vec()))
}

fn particles_from_batch(path: &Path, batch: &RecordBatch) -> Result<ParticleTable> {
    let (vertex_offsets, vertices_x) = read_list_f64(path, batch, "vertices_x")?;
    let (offsets_y, vertices_y) = read_list_f64(path, batch, "vertices_y")?;
    if offsets_y != vertex_offsets {
        return Err(StoreError::inconsistent(
            path,
            "columns `vertices_x` and `vertices_y` have different list lengths",
        ));
    }
    Ok(ParticleTable {
        id: read_u32(path, batch, "id")?,
        fixed: read_bool(path, batch, "fixed")?,
        x: read_f64(path, batch, "x")?,
        y: read_f64(path, batch, "y")?,
        theta: read_f64(path, batch, "theta")?,
        vx: read_f64(path, batch, "vx")?,
        vy: read_f64(path, batch, "vy")?,
        omega: read_f64(path, batch, "omega")?,
        area: read_f64(path, batch, "area")?,
        mass: read_f64(path, batch, "mass")?,
        inertia: read_f64(path, batch, "inertia")?,
        vertex_offsets,
        vertices_x,
        vertices_y,
    })
}

fn contacts_from_batch(path: &Path, batch: &RecordBatch) -> Result<ContactTable> {
    Ok(ContactTable {
        i: read_u32(path, batch, "i")?,
        j: read_u32(path, batch, "j")?,
        sx: read_f64(path, batch, "sx")?,
        sy: read_f64(path, batch, "sy")?,
        nx: read_f64(path, batch, "nx")?,
        ny: read_f64(path, batch, "ny")?,
        overlap_area: read_f64(path, batch, "overlap_area")?,
        char_length: read_f64(path, batch, "char_length")?,
        fn_total: read_f64(path, batch, "fn")?,
        fn_elastic: read_f64(path, batch, "fn_elastic")?,
        ft: read_f64(path, batch, "ft")?,
        fx: read_f64(path, batch, "fx")?,
        fy: read_f64(path, batch, "fy")?,
        mu_eff: read_f64(path, batch, "mu_eff")?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn store_format_exact_round_trips_and_refuses_nan() {
        let dir = Path::new("d");
        for x in [0.1 + 0.2, -0.0, 5e-324, 1e-7, 1e16, f64::MAX, f64::NEG_INFINITY, 9.81] {
            let text = format_exact(dir, "k", x).unwrap();
            assert_eq!(text.parse::<f64>().unwrap().to_bits(), x.to_bits(), "{text}");
        }
        assert_eq!(format_exact(dir, "k", 2.5e-6).unwrap(), "2.5e-6");
        assert!(format_exact(dir, "k", f64::NAN).is_err());
    }

    #[test]
    fn store_reserved_extra_keys_are_refused() {
        let mut meta = StateMeta::default();
        meta.extra.insert(keys::TIME.into(), "1".into());
        let err = meta.to_metadata(Path::new("d")).unwrap_err();
        assert!(err.to_string().contains("sandpile.time"), "{err}");
    }

    #[test]
    fn store_newer_schema_version_is_refused() {
        let mut map = StateMeta::default().to_metadata(Path::new("d")).unwrap();
        assert!(StateMeta::from_metadata(Path::new("f"), &map).is_ok());
        map.insert(keys::SCHEMA_VERSION.into(), (SCHEMA_VERSION + 1).to_string());
        let err = StateMeta::from_metadata(Path::new("f"), &map).unwrap_err();
        assert!(err.to_string().contains("newer"), "{err}");
        map.remove(keys::SCHEMA_VERSION);
        let err = StateMeta::from_metadata(Path::new("f"), &map).unwrap_err();
        assert!(err.to_string().contains("missing"), "{err}");
    }
}
