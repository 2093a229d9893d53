//! store tests: Parquet state round trips, determinism, schemas, atomic files, checkpoints.
//!
//! Expected column names, types and units are spelled out here independently of
//! `src/store/schema.rs`, so a change there that breaks the published format fails a test.

// Test inputs and oracles may use the platform's transcendental functions (clippy.toml keeps
// them out of the simulation path only).
#![allow(clippy::disallowed_methods)]

use std::collections::BTreeMap;
use std::fs;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{Array, ArrayRef, Float32Array, Float64Array, RecordBatch, UInt32Array};
use arrow::datatypes::{DataType, Field, Schema};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::Compression;
use parquet::file::metadata::ParquetMetaData;
use sandpile::model::snapshot::{ContactTable, ParticleTable, StateSnapshot};
use sandpile::store::{
    self, read_state, read_table, read_table_checked, remove_stale_temporaries, write_atomic,
    write_atomic_with, write_batches_atomic, write_state, write_table_atomic, CheckpointStore,
    StateMeta, StoreError, Which,
};

// ------------------------------------------------------------------------------------------
// Fixtures

/// SplitMix64: a tiny deterministic generator, enough for test data.
struct Gen(u64);

impl Gen {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [lo, hi).
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }

    /// A quarter of the time an awkward value: NaNs with payloads (quiet, signalling, negative),
    /// a subnormal, infinities, -0, or arbitrary bits; otherwise uniform in [lo, hi).
    fn any_f64(&mut self, lo: f64, hi: f64) -> f64 {
        if self.next_u64() % 4 != 0 {
            return self.uniform(lo, hi);
        }
        match self.below(8) {
            0 => f64::from_bits(0x7ff8_0000_dead_beef),
            1 => f64::from_bits(0xfff0_0000_0000_0001),
            2 => 5e-324,
            3 => f64::INFINITY,
            4 => f64::NEG_INFINITY,
            5 => -0.0,
            _ => f64::from_bits(self.next_u64()),
        }
    }

    fn below(&mut self, n: u64) -> u64 {
        self.next_u64() % n
    }
}

/// A random snapshot: `n` particles with 6–8 vertices each, about 2n contacts.
fn random_snapshot(seed: u64, n: usize) -> StateSnapshot {
    let mut g = Gen(seed);
    let mut p = ParticleTable { vertex_offsets: vec![0], ..Default::default() };
    for k in 0..n {
        p.id.push(k as u32 * 3 + 1);
        p.fixed.push(g.below(10) == 0);
        let (cx, cy) = (g.uniform(-0.5, 0.5), g.uniform(0.0, 0.3));
        p.x.push(cx);
        p.y.push(cy);
        p.theta.push(g.any_f64(-50.0, 50.0));
        p.vx.push(g.any_f64(-1.0, 1.0));
        p.vy.push(g.any_f64(-1.0, 1.0));
        p.omega.push(g.any_f64(-10.0, 10.0));
        p.area.push(g.uniform(1e-5, 5e-5));
        p.mass.push(g.uniform(0.05, 0.25));
        p.inertia.push(g.uniform(1e-7, 1e-6));
        let corners = 6 + g.below(3) as usize;
        for c in 0..corners {
            let phi = std::f64::consts::TAU * c as f64 / corners as f64;
            p.vertices_x.push(cx + 0.0034 * phi.cos() + g.uniform(-1e-4, 1e-4));
            p.vertices_y.push(cy + 0.0034 * phi.sin() + g.uniform(-1e-4, 1e-4));
        }
        p.vertex_offsets.push(p.vertices_x.len() as u32);
    }
    let mut c = ContactTable::default();
    for _ in 0..2 * n {
        let a = g.below(n as u64) as u32;
        let b = g.below(n as u64) as u32;
        c.i.push(a.min(b) * 3 + 1);
        c.j.push(a.max(b) * 3 + 2);
        for col in [
            &mut c.sx,
            &mut c.sy,
            &mut c.nx,
            &mut c.ny,
            &mut c.overlap_area,
            &mut c.char_length,
            &mut c.fn_total,
            &mut c.fn_elastic,
            &mut c.ft,
            &mut c.fx,
            &mut c.fy,
            &mut c.mu_eff,
        ] {
            col.push(g.any_f64(-1.0, 1.0));
        }
    }
    StateSnapshot { time: 0.1 + 0.2, gravity: 9.81, particles: p, contacts: c }
}

fn meta_for(snap: &StateSnapshot) -> StateMeta {
    let mut meta =
        StateMeta::for_snapshot("post", snap, r#"{"seed":42,"dt":2e-6,"mu":0.54}"#, "0.1.0+test");
    meta.extra.insert("sandpile.job_id".into(), "job-0001".into());
    meta.extra.insert("note".into(), "ünïcödé, \"quotes\" and\nnewlines".into());
    meta
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Asserts two snapshots are identical bit for bit, naming the first differing column.
fn assert_bit_identical(a: &StateSnapshot, b: &StateSnapshot) {
    assert_eq!(a.time.to_bits(), b.time.to_bits(), "time");
    assert_eq!(a.gravity.to_bits(), b.gravity.to_bits(), "gravity");
    let (p, q) = (&a.particles, &b.particles);
    assert_eq!(p.id, q.id, "id");
    assert_eq!(p.fixed, q.fixed, "fixed");
    assert_eq!(p.vertex_offsets, q.vertex_offsets, "vertex_offsets");
    for (name, x, y) in [
        ("x", &p.x, &q.x),
        ("y", &p.y, &q.y),
        ("theta", &p.theta, &q.theta),
        ("vx", &p.vx, &q.vx),
        ("vy", &p.vy, &q.vy),
        ("omega", &p.omega, &q.omega),
        ("area", &p.area, &q.area),
        ("mass", &p.mass, &q.mass),
        ("inertia", &p.inertia, &q.inertia),
        ("vertices_x", &p.vertices_x, &q.vertices_x),
        ("vertices_y", &p.vertices_y, &q.vertices_y),
    ] {
        assert_eq!(bits(x), bits(y), "particles column {name}");
    }
    let (c, d) = (&a.contacts, &b.contacts);
    assert_eq!(c.i, d.i, "i");
    assert_eq!(c.j, d.j, "j");
    for (name, x, y) in [
        ("sx", &c.sx, &d.sx),
        ("sy", &c.sy, &d.sy),
        ("nx", &c.nx, &d.nx),
        ("ny", &c.ny, &d.ny),
        ("overlap_area", &c.overlap_area, &d.overlap_area),
        ("char_length", &c.char_length, &d.char_length),
        ("fn_total", &c.fn_total, &d.fn_total),
        ("fn_elastic", &c.fn_elastic, &d.fn_elastic),
        ("ft", &c.ft, &d.ft),
        ("fx", &c.fx, &d.fx),
        ("fy", &c.fy, &d.fy),
        ("mu_eff", &c.mu_eff, &d.mu_eff),
    ] {
        assert_eq!(bits(x), bits(y), "contacts column {name}");
    }
}

fn parquet_metadata(path: &Path) -> Arc<ParquetMetaData> {
    let file = fs::File::open(path).unwrap();
    ParquetRecordBatchReaderBuilder::try_new(file).unwrap().metadata().clone()
}

/// The Arrow schema embedded as `ARROW:schema`, decoded on its own (what pyarrow shows).
fn embedded_arrow_schema(path: &Path) -> Schema {
    let md = parquet_metadata(path);
    let kv: Vec<_> = md
        .file_metadata()
        .key_value_metadata()
        .unwrap()
        .iter()
        .filter(|kv| kv.key == "ARROW:schema")
        .cloned()
        .collect();
    assert_eq!(kv.len(), 1, "exactly one ARROW:schema entry");
    parquet::arrow::parquet_to_arrow_schema(md.file_metadata().schema_descr(), Some(&kv)).unwrap()
}

/// File-level key-value metadata (what polars' read_parquet_metadata shows).
fn file_kv(path: &Path) -> BTreeMap<String, String> {
    let md = parquet_metadata(path);
    md.file_metadata()
        .key_value_metadata()
        .unwrap()
        .iter()
        .map(|kv| (kv.key.clone(), kv.value.clone().unwrap_or_default()))
        .collect()
}

fn dir_names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> =
        fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    names.sort();
    names
}

fn written_state(seed: u64, n: usize) -> (tempfile::TempDir, StateSnapshot, StateMeta) {
    let dir = tempfile::tempdir().unwrap();
    let snap = random_snapshot(seed, n);
    let meta = meta_for(&snap);
    write_state(dir.path(), &snap, &meta).unwrap();
    (dir, snap, meta)
}

// ------------------------------------------------------------------------------------------
// State files

#[test]
fn store_state_round_trip_is_bit_identical() {
    let (dir, snap, meta) = written_state(1, 300);
    let (back, back_meta) = read_state(dir.path()).unwrap();
    assert_bit_identical(&snap, &back);
    assert_eq!(back_meta.state, meta.state);
    assert_eq!(back_meta.time.to_bits(), meta.time.to_bits());
    assert_eq!(back_meta.gravity.to_bits(), meta.gravity.to_bits());
    assert_eq!(back_meta.params_json, meta.params_json);
    assert_eq!(back_meta.code_version, meta.code_version);
    assert_eq!(back_meta.extra, meta.extra);
    // The generator really produced the awkward values the comparison is meant to cover.
    assert!(snap.particles.theta.iter().any(|x| x.to_bits() == 0x7ff8_0000_dead_beef));
    assert!(snap.contacts.fx.iter().any(|x| x.to_bits() == 0x8000_0000_0000_0000));
    assert!(snap.particles.vertex_offsets.windows(2).all(|w| (6..=8).contains(&(w[1] - w[0]))));
}

/// The particle-stress columns `study run` adds read back by name, bit for bit; a column the
/// file lacks reads as `None`.
#[test]
fn store_extra_particle_columns_read_back_by_name() {
    use sandpile::store::schema::PARTICLE_STRESS_COLUMNS;
    use sandpile::store::state::read_state_with_columns;
    use sandpile::store::{write_state_with_columns, ExtraColumn};
    let snap = random_snapshot(3, 50);
    let meta = meta_for(&snap);
    let values: Vec<Vec<f64>> =
        (0..3).map(|k| (0..50).map(|r| (r * 7 + k) as f64 * -0.1).collect()).collect();
    let columns: Vec<ExtraColumn<'_>> = PARTICLE_STRESS_COLUMNS[..3]
        .iter()
        .zip(&values)
        .map(|(c, v)| ExtraColumn {
            name: c.name,
            values: v,
            unit: c.unit,
            description: c.description,
        })
        .collect();
    let dir = tempfile::tempdir().unwrap();
    write_state_with_columns(dir.path(), &snap, &meta, &columns).unwrap();
    let (back, _, extra) = read_state_with_columns(dir.path(), &PARTICLE_STRESS_COLUMNS).unwrap();
    assert_bit_identical(&snap, &back);
    for k in 0..3 {
        assert_eq!(bits(extra[k].as_deref().unwrap()), bits(&values[k]));
    }
    assert!(extra[3].is_none(), "syy was not written");
}

#[test]
fn store_empty_state_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let snap = StateSnapshot {
        time: 0.0,
        gravity: 0.0,
        particles: ParticleTable { vertex_offsets: vec![0], ..Default::default() },
        contacts: ContactTable::default(),
    };
    write_state(dir.path(), &snap, &meta_for(&snap)).unwrap();
    let (back, _) = read_state(dir.path()).unwrap();
    assert_eq!(back, snap);
}

#[test]
fn store_metadata_floats_round_trip_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let awkward = [
        0.1 + 0.2,
        -0.0,
        5e-324,
        f64::MIN_POSITIVE,
        1.0 / 3.0,
        1e300,
        f64::MAX,
        2e-6 * 7.0,
        f64::INFINITY,
    ];
    for t in awkward {
        let mut snap = random_snapshot(2, 3);
        snap.time = t;
        snap.gravity = -t;
        write_state(dir.path(), &snap, &meta_for(&snap)).unwrap();
        let (back, meta) = read_state(dir.path()).unwrap();
        assert_eq!(back.time.to_bits(), t.to_bits(), "time {t:?}");
        assert_eq!(meta.time.to_bits(), t.to_bits(), "meta time {t:?}");
        assert_eq!(back.gravity.to_bits(), (-t).to_bits(), "gravity {t:?}");
    }
}

#[test]
fn store_nan_time_and_disagreeing_meta_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut snap = random_snapshot(3, 3);
    snap.time = f64::NAN;
    let err = write_state(dir.path(), &snap, &meta_for(&snap)).unwrap_err();
    assert!(err.to_string().contains("sandpile.time"), "{err}");

    let snap = random_snapshot(3, 3);
    let mut meta = meta_for(&snap);
    meta.gravity = 9.80665;
    let err = write_state(dir.path(), &snap, &meta).unwrap_err();
    assert!(err.to_string().contains("gravity"), "{err}");
    assert!(dir_names(dir.path()).is_empty(), "nothing written: {:?}", dir_names(dir.path()));
}

#[test]
fn store_inconsistent_snapshot_is_an_error_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let mut snap = random_snapshot(4, 5);
    snap.particles.vertex_offsets[5] += 1;
    let err = write_state(dir.path(), &snap, &meta_for(&snap)).unwrap_err();
    assert!(err.to_string().contains("vertex_offsets"), "{err}");

    let mut snap = random_snapshot(4, 5);
    snap.contacts.mu_eff.pop();
    let err = write_state(dir.path(), &snap, &meta_for(&snap)).unwrap_err();
    assert!(err.to_string().contains("mu_eff"), "{err}");
}

const PARTICLE_COLUMNS: [(&str, &str); 13] = [
    ("id", "1"),
    ("fixed", "1"),
    ("x", "m"),
    ("y", "m"),
    ("theta", "rad"),
    ("vx", "m/s"),
    ("vy", "m/s"),
    ("omega", "rad/s"),
    ("area", "m^2"),
    ("mass", "kg"),
    ("inertia", "kg m^2"),
    ("vertices_x", "m"),
    ("vertices_y", "m"),
];

const CONTACT_COLUMNS: [(&str, &str); 14] = [
    ("i", "1"),
    ("j", "1"),
    ("sx", "m"),
    ("sy", "m"),
    ("nx", "1"),
    ("ny", "1"),
    ("overlap_area", "m^2"),
    ("char_length", "m"),
    ("fn", "N"),
    ("fn_elastic", "N"),
    ("ft", "N"),
    ("fx", "N"),
    ("fy", "N"),
    ("mu_eff", "1"),
];

fn expected_type(name: &str) -> DataType {
    match name {
        "id" | "i" | "j" => DataType::UInt32,
        "fixed" => DataType::Boolean,
        "vertices_x" | "vertices_y" => {
            DataType::List(Arc::new(Field::new("item", DataType::Float64, false)))
        }
        _ => DataType::Float64,
    }
}

fn assert_schema(path: &Path, schema: &Schema, columns: &[(&str, &str)]) {
    let names: Vec<&str> = schema.fields().iter().map(|f| f.name().as_str()).collect();
    let want: Vec<&str> = columns.iter().map(|(n, _)| *n).collect();
    assert_eq!(names, want, "{}: column order", path.display());
    for (field, (name, unit)) in schema.fields().iter().zip(columns) {
        assert_eq!(field.data_type(), &expected_type(name), "type of {name}");
        assert!(!field.is_nullable(), "{name} nullable");
        assert_eq!(field.metadata().get("unit").map(String::as_str), Some(*unit), "unit of {name}");
        let description = field.metadata().get("description").cloned().unwrap_or_default();
        assert!(description.len() > 10, "description of {name}: {description:?}");
    }
}

#[test]
fn store_schemas_have_exact_columns_types_order_and_units() {
    let (dir, _, _) = written_state(5, 20);
    for (file, columns) in
        [("particles.parquet", &PARTICLE_COLUMNS[..]), ("contacts.parquet", &CONTACT_COLUMNS[..])]
    {
        let path = dir.path().join(file);
        // As parquet-rs reads it, and as the embedded Arrow schema says (pyarrow's view).
        let read = read_table(&path).unwrap().batch.schema();
        assert_schema(&path, &read, columns);
        assert_schema(&path, &embedded_arrow_schema(&path), columns);
    }
    assert_schema(Path::new("particles_schema()"), &store::particles_schema(), &PARTICLE_COLUMNS);
    assert_schema(Path::new("contacts_schema()"), &store::contacts_schema(), &CONTACT_COLUMNS);
    // Sign conventions are written down where a user of the file sees them.
    let contacts = store::contacts_schema();
    let nx = contacts.field_with_name("nx").unwrap().metadata()["description"].clone();
    assert!(nx.contains("from particle i towards particle j"), "{nx}");
    let fx = contacts.field_with_name("fx").unwrap().metadata()["description"].clone();
    assert!(fx.contains("on j by i"), "{fx}");
}

#[test]
fn store_files_are_zstd_compressed_with_bounded_row_groups() {
    let (dir, _, _) = written_state(6, 300);
    for file in ["particles.parquet", "contacts.parquet"] {
        let md = parquet_metadata(&dir.path().join(file));
        assert!(md.num_row_groups() >= 1, "{file}: no row groups");
        for rg in md.row_groups() {
            assert!(rg.num_rows() as usize <= store::table::MAX_ROW_GROUP_ROWS);
            for col in rg.columns() {
                assert!(
                    matches!(col.compression(), Compression::ZSTD(_)),
                    "{file}: column {} is {:?}",
                    col.column_path(),
                    col.compression()
                );
            }
        }
    }
}

#[test]
fn store_provenance_is_in_schema_and_file_metadata() {
    let (dir, snap, meta) = written_state(7, 10);
    let want = [
        ("sandpile.state", "post".to_string()),
        ("sandpile.time", format!("{:?}", snap.time)),
        ("sandpile.gravity", "9.81".to_string()),
        ("sandpile.params", meta.params_json.clone()),
        ("sandpile.code_version", "0.1.0+test".to_string()),
        ("sandpile.schema_version", store::SCHEMA_VERSION.to_string()),
        ("sandpile.job_id", "job-0001".to_string()),
        ("note", meta.extra["note"].clone()),
    ];
    for (file, table) in [("particles.parquet", "particles"), ("contacts.parquet", "contacts")] {
        let path = dir.path().join(file);
        let kv = file_kv(&path);
        let embedded = embedded_arrow_schema(&path);
        for (key, value) in want.iter().chain([&("sandpile.table", table.to_string())]) {
            assert_eq!(kv.get(*key), Some(value), "{file}: file key-value metadata {key}");
            assert_eq!(
                embedded.metadata().get(key),
                Some(value),
                "{file}: Arrow schema metadata {key}"
            );
        }
    }
    let digest = &file_kv(&dir.path().join("contacts.parquet"))["sandpile.particles_blake3"];
    let particles = fs::read(dir.path().join("particles.parquet")).unwrap();
    assert_eq!(digest, &blake3::hash(&particles).to_hex().to_string());
}

#[test]
fn store_writing_the_same_snapshot_twice_gives_identical_bytes() {
    let snap = random_snapshot(8, 300);
    let meta = meta_for(&snap);
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    write_state(a.path(), &snap, &meta).unwrap();
    let first: Vec<Vec<u8>> = ["particles.parquet", "contacts.parquet"]
        .iter()
        .map(|f| fs::read(a.path().join(f)).unwrap())
        .collect();
    // Another directory, and the same directory again (overwriting).
    write_state(b.path(), &snap, &meta).unwrap();
    write_state(a.path(), &snap, &meta).unwrap();
    for (k, file) in ["particles.parquet", "contacts.parquet"].iter().enumerate() {
        assert_eq!(fs::read(b.path().join(file)).unwrap(), first[k], "{file} in another dir");
        assert_eq!(fs::read(a.path().join(file)).unwrap(), first[k], "{file} rewritten");
    }
    assert_eq!(dir_names(a.path()), ["contacts.parquet", "particles.parquet"]);
}

#[test]
fn store_torn_state_is_detected() {
    // Simulates a kill between the two atomic writes: new particles next to old contacts.
    let (dir, _, _) = written_state(9, 30);
    let old_contacts = fs::read(dir.path().join("contacts.parquet")).unwrap();
    let newer = random_snapshot(10, 30);
    write_state(dir.path(), &newer, &meta_for(&newer)).unwrap();
    fs::write(dir.path().join("contacts.parquet"), old_contacts).unwrap();
    let err = read_state(dir.path()).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, StoreError::Inconsistent { .. }), "{msg}");
    assert!(msg.contains("contacts.parquet") && msg.contains("torn"), "{msg}");
}

/// Rewrites `dir/particles.parquet` with `edit` applied to its columns (metadata kept).
fn rewrite_particles(dir: &Path, edit: impl FnOnce(&mut Vec<Field>, &mut Vec<ArrayRef>)) {
    let path = dir.join("particles.parquet");
    let table = read_table(&path).unwrap();
    let mut fields: Vec<Field> =
        table.batch.schema().fields().iter().map(|f| f.as_ref().clone()).collect();
    let mut columns = table.batch.columns().to_vec();
    edit(&mut fields, &mut columns);
    let batch = RecordBatch::try_new(Arc::new(Schema::new(fields)), columns).unwrap();
    write_table_atomic(&path, &batch, &table.metadata).unwrap();
}

fn position(fields: &[Field], name: &str) -> usize {
    fields.iter().position(|f| f.name() == name).unwrap()
}

#[test]
fn store_missing_column_error_names_file_and_column() {
    let (dir, _, _) = written_state(11, 10);
    rewrite_particles(dir.path(), |fields, columns| {
        let k = position(fields, "omega");
        fields.remove(k);
        columns.remove(k);
    });
    let err = read_state(dir.path()).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, StoreError::MissingColumn { .. }), "{msg}");
    assert!(msg.contains("particles.parquet") && msg.contains("`omega`"), "{msg}");
}

#[test]
fn store_mistyped_column_error_names_file_column_and_types() {
    let (dir, _, _) = written_state(12, 10);
    rewrite_particles(dir.path(), |fields, columns| {
        let k = position(fields, "mass");
        let mass = columns[k].as_any().downcast_ref::<Float64Array>().unwrap();
        let narrowed: Float32Array = mass.iter().map(|v| v.map(|v| v as f32)).collect();
        fields[k] = Field::new("mass", DataType::Float32, false);
        columns[k] = Arc::new(narrowed);
    });
    let err = read_state(dir.path()).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, StoreError::ColumnType { .. }), "{msg}");
    assert!(msg.contains("particles.parquet") && msg.contains("`mass`"), "{msg}");
    assert!(msg.contains("Float32") && msg.contains("Float64"), "{msg}");
}

#[test]
fn store_nulls_in_a_required_column_are_reported() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("boxes.parquet");
    let schema = Schema::new(vec![Field::new("count", DataType::UInt32, true)]);
    let batch = RecordBatch::try_new(
        Arc::new(schema),
        vec![Arc::new(UInt32Array::from(vec![Some(1), None, Some(3)]))],
    )
    .unwrap();
    write_table_atomic(&path, &batch, &BTreeMap::new()).unwrap();
    let expected = Schema::new(vec![Field::new("count", DataType::UInt32, false)]);
    let err = read_table_checked(&path, &expected).unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains("boxes.parquet") && msg.contains("`count`") && msg.contains("null"));
}

#[test]
fn store_generic_table_round_trips_with_metadata_and_row_group_limit() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("strain.parquet");
    let schema = Arc::new(Schema::new(vec![
        store::schema::field("cell", DataType::UInt32, "1", "RVE cell index."),
        store::schema::field("exx", DataType::Float64, "1", "Strain xx, compression negative."),
    ]));
    let rows = store::table::MAX_ROW_GROUP_ROWS + 10;
    let make = |range: std::ops::Range<usize>| {
        RecordBatch::try_new(
            schema.clone(),
            vec![
                Arc::new(UInt32Array::from_iter_values(range.clone().map(|k| k as u32))),
                Arc::new(Float64Array::from_iter_values(range.map(|k| (k as f64).sqrt() - 1.0))),
            ],
        )
        .unwrap()
    };
    let batches = [make(0..1000), make(1000..rows)];
    let metadata: BTreeMap<String, String> =
        [("sandpile.method".to_string(), "cambou".to_string())].into();
    write_batches_atomic(&path, &schema, &batches, &metadata).unwrap();

    let table = read_table(&path).unwrap();
    assert_eq!(table.metadata.get("sandpile.method").map(String::as_str), Some("cambou"));
    assert!(!table.metadata.contains_key("ARROW:schema"));
    assert_eq!(table.batch.num_rows(), rows);
    let exx = table.batch.column(1).as_any().downcast_ref::<Float64Array>().unwrap();
    let want: Vec<u64> = (0..rows).map(|k| ((k as f64).sqrt() - 1.0).to_bits()).collect();
    assert_eq!(bits(exx.values()), want);
    assert_eq!(table.batch.schema().field(1).metadata()["unit"], "1");
    assert_eq!(parquet_metadata(&path).num_row_groups(), 2, "row-group row limit applied");
    assert!(dir_names(dir.path()) == ["strain.parquet"]);
}

// ------------------------------------------------------------------------------------------
// Atomic files

#[test]
fn store_atomic_write_replaces_and_leaves_no_temporary() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("report.json");
    write_atomic(&path, b"first").unwrap();
    write_atomic(&path, b"second").unwrap();
    assert_eq!(fs::read(&path).unwrap(), b"second");
    assert_eq!(dir_names(dir.path()), ["report.json"]);
}

#[test]
fn store_atomic_temporary_is_a_dot_file_next_to_the_target() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("particles.parquet");
    let seen = write_atomic_with(&path, |file| {
        use std::io::Write;
        file.write_all(b"data").unwrap();
        Ok::<_, StoreError>(dir_names(dir.path()))
    })
    .unwrap();
    assert_eq!(seen.len(), 1, "{seen:?}");
    assert!(seen[0].starts_with(".particles.parquet.tmp-"), "{seen:?}");
    assert!(store::atomic::is_temporary_name(&seen[0]));
    assert_eq!(dir_names(dir.path()), ["particles.parquet"]);
}

#[test]
fn store_failing_closure_leaves_neither_target_nor_temporary() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("fields.parquet");
    let failing = |file: &mut fs::File| -> Result<(), anyhow::Error> {
        use std::io::Write;
        file.write_all(b"half a file")?;
        anyhow::bail!("encoder failed")
    };
    let err = write_atomic_with(&path, failing).unwrap_err();
    assert_eq!(err.to_string(), "encoder failed");
    assert!(dir_names(dir.path()).is_empty(), "{:?}", dir_names(dir.path()));

    // With an existing target, the target is untouched.
    write_atomic(&path, b"good").unwrap();
    write_atomic_with(&path, failing).unwrap_err();
    assert_eq!(fs::read(&path).unwrap(), b"good");
    assert_eq!(dir_names(dir.path()), ["fields.parquet"]);
}

#[test]
fn store_stale_temporaries_are_removed_and_nothing_else() {
    let dir = tempfile::tempdir().unwrap();
    for name in [".particles.parquet.tmp-123-0", ".checkpoint.bin.tmp-9-4", "particles.parquet"] {
        fs::write(dir.path().join(name), b"x").unwrap();
    }
    fs::write(dir.path().join(".hidden"), b"keep").unwrap();
    let removed = remove_stale_temporaries(dir.path()).unwrap();
    assert_eq!(removed.len(), 2, "{removed:?}");
    assert_eq!(dir_names(dir.path()), [".hidden", "particles.parquet"]);
}

// ------------------------------------------------------------------------------------------
// Checkpoints

fn payload(tag: u8, len: usize) -> Vec<u8> {
    (0..len).map(|k| (k as u8).wrapping_mul(31).wrapping_add(tag)).collect()
}

/// A store with two generations: previous = payload(1), latest = payload(2).
fn two_generations() -> (tempfile::TempDir, CheckpointStore) {
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::new(dir.path());
    store.save(&payload(1, 1000)).unwrap();
    store.save(&payload(2, 1200)).unwrap();
    (dir, store)
}

fn assert_fell_back(store: &CheckpointStore, defect_word: &str) {
    let loaded = store.load().unwrap().expect("a checkpoint");
    assert_eq!(loaded.which, Which::Previous);
    assert_eq!(loaded.payload, payload(1, 1000));
    assert_eq!(loaded.warnings.len(), 1);
    let w = &loaded.warnings[0];
    assert!(w.contains("checkpoint.bin") && w.contains(defect_word), "{w}");
}

#[test]
fn store_checkpoint_round_trip_keeps_two_generations() {
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::new(dir.path().join("job"));
    assert_eq!(store.load().unwrap(), None);
    store.save(&payload(1, 1000)).unwrap();
    let loaded = store.load().unwrap().unwrap();
    assert_eq!(
        (loaded.which, loaded.payload, loaded.warnings),
        (Which::Latest, payload(1, 1000), vec![])
    );
    store.save(&payload(2, 1200)).unwrap();
    let loaded = store.load().unwrap().unwrap();
    assert_eq!((loaded.which, loaded.payload), (Which::Latest, payload(2, 1200)));
    let prev = fs::read(store.previous_path()).unwrap();
    assert_eq!(store::checkpoint::decode(&prev).unwrap(), &payload(1, 1000)[..]);
    store.save(&[]).unwrap();
    assert_eq!(store.load().unwrap().unwrap().payload, Vec::<u8>::new());
    assert_eq!(dir_names(store.dir()), ["checkpoint.bin", "checkpoint.prev.bin"]);

    store.clear().unwrap();
    assert_eq!(store.load().unwrap(), None);
    assert!(dir_names(store.dir()).is_empty());
}

#[test]
fn store_checkpoint_header_layout_is_little_endian() {
    let bytes = store::checkpoint::encode(b"abc");
    assert_eq!(&bytes[0..8], b"SANDCKPT");
    assert_eq!(bytes[8..12], 1u32.to_le_bytes());
    assert_eq!(bytes[12..20], 3u64.to_le_bytes());
    assert_eq!(bytes[20..24], crc32fast::hash(b"abc").to_le_bytes());
    assert_eq!(&bytes[24..], b"abc");
}

#[test]
fn store_truncated_latest_checkpoint_falls_back_to_previous() {
    let full = HEADER + 1200;
    for cut in [0, 1, 8, 23, 24, 25, 600, full - 1] {
        let (_dir, store) = two_generations();
        let bytes = fs::read(store.latest_path()).unwrap();
        assert_eq!(bytes.len(), full);
        fs::write(store.latest_path(), &bytes[..cut]).unwrap();
        let word = if cut < HEADER { "truncated header" } else { "length mismatch" };
        assert_fell_back(&store, word);
    }
}

const HEADER: usize = store::checkpoint::HEADER_LEN;

#[test]
fn store_flipped_byte_in_checkpoint_is_detected() {
    for (offset, word) in [
        (HEADER + 700, "crc mismatch"),
        (HEADER, "crc mismatch"),
        (21, "crc mismatch"),
        (3, "bad magic"),
        (9, "unsupported format version"),
        (13, "length mismatch"),
    ] {
        let (_dir, store) = two_generations();
        let mut bytes = fs::read(store.latest_path()).unwrap();
        bytes[offset] ^= 0x10;
        fs::write(store.latest_path(), &bytes).unwrap();
        assert_fell_back(&store, word);
    }
    // Appended garbage is not a complete checkpoint either.
    let (_dir, store) = two_generations();
    let mut bytes = fs::read(store.latest_path()).unwrap();
    bytes.push(0);
    fs::write(store.latest_path(), &bytes).unwrap();
    assert_fell_back(&store, "length mismatch");
}

#[test]
fn store_both_checkpoints_corrupt_is_an_error_naming_both() {
    let (_dir, store) = two_generations();
    let latest = fs::read(store.latest_path()).unwrap();
    fs::write(store.latest_path(), &latest[..100]).unwrap();
    let mut prev = fs::read(store.previous_path()).unwrap();
    prev[HEADER + 5] ^= 1;
    fs::write(store.previous_path(), &prev).unwrap();
    let err = store.load().unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, StoreError::NoUsableCheckpoint { .. }), "{msg}");
    assert!(msg.contains("checkpoint.bin: length mismatch"), "{msg}");
    assert!(msg.contains("checkpoint.prev.bin: crc mismatch"), "{msg}");

    // A corrupt latest without any previous is an error too, not "no checkpoint".
    fs::remove_file(store.previous_path()).unwrap();
    let msg = store.load().unwrap_err().to_string();
    assert!(msg.contains("checkpoint.prev.bin: file is missing"), "{msg}");
}

#[test]
fn store_kill_between_renames_leaves_previous_loadable() {
    // A kill after "current → prev" and before "temporary → current".
    let (_dir, store) = two_generations();
    fs::remove_file(store.previous_path()).unwrap();
    fs::rename(store.latest_path(), store.previous_path()).unwrap();
    fs::write(store.dir().join(".checkpoint.bin.tmp-999-0"), b"SANDCKPT half").unwrap();
    let loaded = store.load().unwrap().unwrap();
    assert_eq!((loaded.which, &loaded.payload), (Which::Previous, &payload(2, 1200)));
    assert!(
        loaded.warnings[0].contains("checkpoint.bin: file is missing"),
        "{:?}",
        loaded.warnings
    );

    // The next save publishes a new latest and keeps that previous generation.
    store.save(&payload(3, 10)).unwrap();
    let loaded = store.load().unwrap().unwrap();
    assert_eq!((loaded.which, loaded.payload), (Which::Latest, payload(3, 10)));
    let prev = fs::read(store.previous_path()).unwrap();
    assert_eq!(store::checkpoint::decode(&prev).unwrap(), &payload(2, 1200)[..]);
    store.clear().unwrap();
    assert!(dir_names(store.dir()).is_empty(), "{:?}", dir_names(store.dir()));
}

#[test]
fn store_damaged_latest_never_displaces_a_good_previous() {
    let (_dir, store) = two_generations();
    let latest = fs::read(store.latest_path()).unwrap();
    fs::write(store.latest_path(), &latest[..50]).unwrap();
    store.save(&payload(4, 64)).unwrap();
    let prev = fs::read(store.previous_path()).unwrap();
    assert_eq!(store::checkpoint::decode(&prev).unwrap(), &payload(1, 1000)[..]);
    assert_eq!(store.load().unwrap().unwrap().payload, payload(4, 64));
}
