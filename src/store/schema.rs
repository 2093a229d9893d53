//! Every Arrow schema sandpile writes and every Parquet file name, in one place, with units and
//! sign conventions: the state tables (`particles.parquet`, `contacts.parquet`), a job's
//! history (`frames.parquet`), its analysis tables (`analysis/boxes.parquet`,
//! `analysis/strain.parquet`) and a study's reduced tables (`reduced/fields.parquet`,
//! `reduced/profiles.parquet`). Readers find columns by name.
//!
//! Each field carries Arrow field metadata `unit` (SI, written as plain text: `m`, `m^2`, `kg`,
//! `kg m^2`, `rad`, `m/s`, `rad/s`, `N`, `1` for dimensionless) and `description`. All columns are
//! non-nullable. The model is two-dimensional (SPEC: density in kg/m², Young's modulus in N/m),
//! so masses come out in kg and forces in N; both are "per unit depth" of a 3D slab.
//!
//! Bump [`SCHEMA_VERSION`] on any change a reader must know about (renamed, retyped, removed or
//! re-meant columns); readers refuse files with a newer version.

use std::sync::Arc;

use arrow::datatypes::{DataType, Field, FieldRef, Schema, SchemaRef};

/// Version of the on-disk layout of every sandpile table; written as `sandpile.schema_version`.
pub const SCHEMA_VERSION: u32 = 1;

/// A state's particle table, in the state's directory.
pub const PARTICLES_FILE: &str = "particles.parquet";
/// A state's contact table, in the state's directory.
pub const CONTACTS_FILE: &str = "contacts.parquet";
/// The merged history of a job, in the job directory.
pub const FRAMES_FILE: &str = "frames.parquet";
/// Folder of a job (or state directory) holding the analysis tables.
pub const ANALYSIS_DIR: &str = "analysis";
/// Box stresses of every state, in [`ANALYSIS_DIR`].
pub const BOXES_FILE: &str = "boxes.parquet";
/// Strains from the reference state to every other, in [`ANALYSIS_DIR`].
pub const STRAIN_FILE: &str = "strain.parquet";
/// Folder of the reduced tables in a study's output directory.
pub const REDUCED_DIR: &str = "reduced";
/// The per-box ensemble table, in [`REDUCED_DIR`].
pub const FIELDS_FILE: &str = "fields.parquet";
/// The bottom-row ensemble table, in [`REDUCED_DIR`].
pub const PROFILES_FILE: &str = "profiles.parquet";

/// Version of the layout of the reduced tables and of `reduced/summary.json`.
pub const REDUCED_FORMAT: u32 = 1;

/// Field-metadata key holding a column's unit.
pub const UNIT_KEY: &str = "unit";
/// Field-metadata key holding a column's description.
pub const DESCRIPTION_KEY: &str = "description";

/// Metadata keys written by sandpile (schema and file level).
pub mod keys {
    /// Name of the recorded state ("pre", "post", …).
    pub const STATE: &str = "sandpile.state";
    /// Simulated time in s, shortest round-trip decimal (see `state` module docs).
    pub const TIME: &str = "sandpile.time";
    /// Gravity magnitude in m/s², shortest round-trip decimal.
    pub const GRAVITY: &str = "sandpile.gravity";
    /// The job's resolved parameters as JSON.
    pub const PARAMS: &str = "sandpile.params";
    /// Version of the code that wrote the file.
    pub const CODE_VERSION: &str = "sandpile.code_version";
    /// [`super::SCHEMA_VERSION`] at writing time.
    pub const SCHEMA_VERSION: &str = "sandpile.schema_version";
    /// Which table of a state this file is ("particles" or "contacts").
    pub const TABLE: &str = "sandpile.table";
    /// In `contacts.parquet`: BLAKE3 hex digest of the `particles.parquet` written with it.
    pub const PARTICLES_BLAKE3: &str = "sandpile.particles_blake3";
    /// In the reduced tables: the ids of the jobs averaged, as a JSON list.
    pub const JOBS_USED: &str = "sandpile.jobs_used";
    /// Prefix of every sandpile key; caller extras are written as given.
    pub const PREFIX: &str = "sandpile.";
}

/// Logical type of a column, mapped to one Arrow type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColumnKind {
    U32,
    Bool,
    F64,
    /// `List<Float64>` with non-nullable items.
    ListF64,
}

impl ColumnKind {
    /// The Arrow type of this kind.
    pub fn data_type(self) -> DataType {
        match self {
            ColumnKind::U32 => DataType::UInt32,
            ColumnKind::Bool => DataType::Boolean,
            ColumnKind::F64 => DataType::Float64,
            ColumnKind::ListF64 => DataType::List(list_item_field()),
        }
    }
}

/// One column: name, type, unit and meaning.
#[derive(Debug, Clone, Copy)]
pub struct ColumnSpec {
    pub name: &'static str,
    pub kind: ColumnKind,
    pub unit: &'static str,
    pub description: &'static str,
}

impl ColumnSpec {
    /// The non-nullable Arrow field with `unit` and `description` metadata.
    pub fn field(&self) -> Field {
        field(self.name, self.kind.data_type(), self.unit, self.description)
    }
}

/// A non-nullable field with `unit` and `description` metadata: the constructor for every
/// sandpile column, including other modules' tables.
pub fn field(name: &str, data_type: DataType, unit: &str, description: &str) -> Field {
    Field::new(name, data_type, false)
        .with_metadata([(UNIT_KEY, unit), (DESCRIPTION_KEY, description)])
}

/// The item field of every list column: `item`, Float64, non-nullable.
pub fn list_item_field() -> FieldRef {
    Arc::new(Field::new_list_field(DataType::Float64, false))
}

/// The fields `names` of `schema`, in that order: the columns a reader needs of a table.
///
/// # Panics
/// If `schema` has no field of one of the names (a programming error).
pub fn select<'a>(schema: &Schema, names: impl IntoIterator<Item = &'a str>) -> Schema {
    let field = |name: &str| match schema.field_with_name(name) {
        Ok(f) => f.clone(),
        Err(_) => panic!("no column {name:?} in the schema"),
    };
    Schema::new(names.into_iter().map(field).collect::<Vec<_>>())
}

/// Schema of the given columns, in order, without schema-level metadata.
pub fn schema_of(columns: &[ColumnSpec]) -> SchemaRef {
    Arc::new(Schema::new(columns.iter().map(ColumnSpec::field).collect::<Vec<_>>()))
}

/// Columns of `particles.parquet`, in file order. Rows are sorted by `id`.
pub const PARTICLE_COLUMNS: &[ColumnSpec] = &[
    ColumnSpec {
        name: "id",
        kind: ColumnKind::U32,
        unit: "1",
        description: "Persistent particle id, assigned at creation and never reused; rows are \
                      sorted by id.",
    },
    ColumnSpec {
        name: "fixed",
        kind: ColumnKind::Bool,
        unit: "1",
        description: "True for immovable floor particles.",
    },
    ColumnSpec {
        name: "x",
        kind: ColumnKind::F64,
        unit: "m",
        description: "Centre of mass (polygon centroid) x, world frame.",
    },
    ColumnSpec {
        name: "y",
        kind: ColumnKind::F64,
        unit: "m",
        description: "Centre of mass (polygon centroid) y, world frame; y points up, gravity \
                      acts along -y.",
    },
    ColumnSpec {
        name: "theta",
        kind: ColumnKind::F64,
        unit: "rad",
        description: "Orientation, counter-clockwise positive, unwrapped (accumulated since \
                      creation, not reduced to [0, 2pi)).",
    },
    ColumnSpec {
        name: "vx",
        kind: ColumnKind::F64,
        unit: "m/s",
        description: "Velocity of the centre of mass, x component.",
    },
    ColumnSpec {
        name: "vy",
        kind: ColumnKind::F64,
        unit: "m/s",
        description: "Velocity of the centre of mass, y component.",
    },
    ColumnSpec {
        name: "omega",
        kind: ColumnKind::F64,
        unit: "rad/s",
        description: "Angular velocity, counter-clockwise positive.",
    },
    ColumnSpec {
        name: "area",
        kind: ColumnKind::F64,
        unit: "m^2",
        description: "Polygon area (the particle volume V_p of the 2D model).",
    },
    ColumnSpec {
        name: "mass",
        kind: ColumnKind::F64,
        unit: "kg",
        description: "Mass rho*area (2D model, density in kg/m^2). Fixed particles report their \
                      polygon's mass too, although the engine treats them as immovable.",
    },
    ColumnSpec {
        name: "inertia",
        kind: ColumnKind::F64,
        unit: "kg m^2",
        description: "Moment of inertia about the centre of mass; same convention for fixed \
                      particles as mass.",
    },
    ColumnSpec {
        name: "vertices_x",
        kind: ColumnKind::ListF64,
        unit: "m",
        description: "Polygon corner x coordinates, world frame, counter-clockwise; list i \
                      pairs element-wise with vertices_y.",
    },
    ColumnSpec {
        name: "vertices_y",
        kind: ColumnKind::ListF64,
        unit: "m",
        description: "Polygon corner y coordinates, world frame, counter-clockwise; list i \
                      pairs element-wise with vertices_x.",
    },
];

/// Columns of `contacts.parquet`, in file order. Rows are sorted by (i, j).
///
/// Sign conventions: n points from particle i towards particle j; t = z_hat x n = (-ny, nx).
/// (fx, fy) = fn*n + ft*t is the force on j exerted by i, acting at s; i feels its negative.
pub const CONTACT_COLUMNS: &[ColumnSpec] = &[
    ColumnSpec {
        name: "i",
        kind: ColumnKind::U32,
        unit: "1",
        description: "Particle id of the first particle of the pair; i < j.",
    },
    ColumnSpec {
        name: "j",
        kind: ColumnKind::U32,
        unit: "1",
        description: "Particle id of the second particle of the pair; i < j.",
    },
    ColumnSpec {
        name: "sx",
        kind: ColumnKind::F64,
        unit: "m",
        description: "Contact point s, x; all contact forces act at s.",
    },
    ColumnSpec {
        name: "sy",
        kind: ColumnKind::F64,
        unit: "m",
        description: "Contact point s, y; all contact forces act at s.",
    },
    ColumnSpec {
        name: "nx",
        kind: ColumnKind::F64,
        unit: "1",
        description: "Unit contact normal n, x; n points from particle i towards particle j.",
    },
    ColumnSpec {
        name: "ny",
        kind: ColumnKind::F64,
        unit: "1",
        description: "Unit contact normal n, y; n points from particle i towards particle j.",
    },
    ColumnSpec {
        name: "overlap_area",
        kind: ColumnKind::F64,
        unit: "m^2",
        description: "Area A of the overlap polygon of i and j.",
    },
    ColumnSpec {
        name: "char_length",
        kind: ColumnKind::F64,
        unit: "m",
        description: "Characteristic length l = |r_i||r_j|/(|r_i|+|r_j|), r_k = s - centre of \
                      mass of k.",
    },
    ColumnSpec {
        name: "fn",
        kind: ColumnKind::F64,
        unit: "N",
        description: "Normal force on j by i along n (elastic plus damping), per unit depth. \
                      Always >= 0: repulsive, i.e. the contact is in compression. Stress \
                      tensors derived from it count compression negative.",
    },
    ColumnSpec {
        name: "fn_elastic",
        kind: ColumnKind::F64,
        unit: "N",
        description: "Elastic part Y*A/l of fn, per unit depth, >= 0.",
    },
    ColumnSpec {
        name: "ft",
        kind: ColumnKind::F64,
        unit: "N",
        description: "Tangential force on j by i along t = z_hat x n = (-ny, nx), signed, per \
                      unit depth.",
    },
    ColumnSpec {
        name: "fx",
        kind: ColumnKind::F64,
        unit: "N",
        description: "Total contact force on j by i, x: fn*nx - ft*ny; the force on i is its \
                      negative.",
    },
    ColumnSpec {
        name: "fy",
        kind: ColumnKind::F64,
        unit: "N",
        description: "Total contact force on j by i, y: fn*ny + ft*nx; the force on i is its \
                      negative.",
    },
    ColumnSpec {
        name: "mu_eff",
        kind: ColumnKind::F64,
        unit: "1",
        description: "Friction mobilisation |ft| / fn_elastic, in [0, mu].",
    },
];

/// The columns `study run` adds to `particles.parquet`, after [`PARTICLE_COLUMNS`]: the
/// particle stress σ^p = (1/A_p) Σ_c r^c ⊗ f^c (SPEC §7), components xx, xy, yx, yy.
pub const PARTICLE_STRESS_COLUMNS: [ColumnSpec; 4] = {
    const fn stress(name: &'static str) -> ColumnSpec {
        ColumnSpec {
            name,
            kind: ColumnKind::F64,
            unit: "N/m",
            description: "particle stress (1/A_p) Σ_c r^c_a f^c_b, r from the centre of mass to \
                          the contact point, f the force on the particle; compression negative",
        }
    }
    [stress("sxx"), stress("sxy"), stress("syx"), stress("syy")]
};

/// Schema of `particles.parquet` (without provenance metadata).
pub fn particles_schema() -> SchemaRef {
    schema_of(PARTICLE_COLUMNS)
}

/// Schema of `contacts.parquet` (without provenance metadata).
pub fn contacts_schema() -> SchemaRef {
    schema_of(CONTACT_COLUMNS)
}

// ---------------------------------------------------------------------------------------------
// A job's history

/// Schema of `frames.parquet` (and of its parts).
pub fn frames_schema() -> SchemaRef {
    let f64_field = |name: &str, unit: &str, description: &str| {
        field(name, DataType::Float64, unit, description)
    };
    let list = |name: &str, description: &str| {
        field(name, DataType::List(list_item_field()), "m", description)
    };
    Arc::new(Schema::new(vec![
        field("frame", DataType::UInt32, "1", "Frame index, 0, 1, 2, ... in the job's order."),
        field(
            "state",
            DataType::Utf8,
            "1",
            "State the frame leads to: pre while pouring and settling, the relaxation target \
             while ramping and relaxing.",
        ),
        field("phase", DataType::Utf8, "1", "pouring, settling, ramping or relaxing."),
        field("step", DataType::UInt64, "1", "Time steps taken since the job began."),
        f64_field("time", "s", "Simulated time (a relaxation restarts at the pre state's time)."),
        f64_field("gravity", "m/s^2", "Magnitude of gravity, acting along -y."),
        field("id", DataType::UInt32, "1", "Persistent particle id; rows of a frame sorted by id."),
        field("fixed", DataType::Boolean, "1", "True for immovable floor particles."),
        f64_field("x", "m", "Centre of mass x."),
        f64_field("y", "m", "Centre of mass y."),
        f64_field("theta", "rad", "Orientation, counter-clockwise, unwrapped."),
        f64_field("vx", "m/s", "Velocity x."),
        f64_field("vy", "m/s", "Velocity y."),
        f64_field("omega", "rad/s", "Angular velocity, counter-clockwise."),
        list(
            "corners_x",
            "Body-frame corner x (world = centre + R(theta) corner), counter-clockwise; on the \
             particle's first row in the file only, empty after.",
        ),
        list(
            "corners_y",
            "Body-frame corner y, pairs with corners_x; on the particle's first row in the file \
             only, empty after.",
        ),
    ]))
}

// ---------------------------------------------------------------------------------------------
// Analysis tables (every column non-nullable; flagged strain rows hold NaN)

/// Schema version of the analysis tables (written as `sandpile.schema_version` beside the
/// state tables' own).
pub const ANALYSIS_SCHEMA_VERSION: u32 = 1;

const BOX_BOUNDS: [(&str, &str); 6] = [
    ("x0", "Left edge of the box (inclusive)."),
    ("y0", "Bottom edge of the box (inclusive)."),
    ("x1", "Right edge of the box (exclusive)."),
    ("y1", "Top edge of the box (exclusive)."),
    ("xc", "Box centre, x."),
    ("yc", "Box centre, y."),
];

/// Box index and bounds columns of both analysis tables.
fn index_fields() -> Vec<Field> {
    let mut fields = vec![
        field("ix", DataType::Int32, "1", "Box column; 0 is centred on the pile axis x = 0."),
        field("iy", DataType::Int32, "1", "Box row; 0 sits on the floor top."),
    ];
    fields.extend(BOX_BOUNDS.iter().map(|(n, d)| field(n, DataType::Float64, "m", d)));
    fields
}

/// Schema of `boxes.parquet`: rows by (state, iy, ix).
pub fn boxes_schema() -> SchemaRef {
    let mut fields = vec![field("state", DataType::Utf8, "1", "Name of the state (pre, post, …).")];
    fields.extend(index_fields());
    fields.push(field(
        "n_particles",
        DataType::UInt32,
        "1",
        "Movable particles whose centre of mass lies in the box.",
    ));
    fields.push(field(
        "solid_fraction",
        DataType::Float64,
        "1",
        "Sum of the particle areas in the box over the box area.",
    ));
    for (name, what) in [
        ("sxx", "xx (branch x, force x)"),
        ("sxy", "xy (branch x, force y)"),
        ("syx", "yx (branch y, force x)"),
        ("syy", "yy (branch y, force y)"),
    ] {
        fields.push(field(
            name,
            DataType::Float64,
            "N/m",
            &format!(
                "Box stress component {what}: (1/L^2) sum_p A_p sigma^p, compression negative."
            ),
        ));
    }
    Arc::new(Schema::new(fields))
}

/// Schema of `strain.parquet`: rows by (from_state, to_state, method, iy, ix).
pub fn strain_schema() -> SchemaRef {
    let mut fields = vec![
        field("from_state", DataType::Utf8, "1", "State the increment starts from (pre)."),
        field("to_state", DataType::Utf8, "1", "State the increment ends in (a post state)."),
        field(
            "method",
            DataType::Utf8,
            "1",
            "cambou, cundall, liao, derivative (spacing h) or derivative_box_means.",
        ),
    ];
    fields.extend(index_fields());
    fields.push(field(
        "n_used",
        DataType::UInt32,
        "1",
        "Samples of the estimate: contacts (cambou, liao) or particles (cundall, derivative).",
    ));
    for (name, what) in [
        ("dux_dx", "d u_x / d x"),
        ("dux_dy", "d u_x / d y"),
        ("duy_dx", "d u_y / d x"),
        ("duy_dy", "d u_y / d y"),
    ] {
        fields.push(field(
            name,
            DataType::Float64,
            "1",
            &format!("Displacement gradient {what}; NaN unless flag is ok or one_sided."),
        ));
    }
    fields.push(field("uxx", DataType::Float64, "1", "Strain d u_x/d x, extension positive."));
    fields.push(field("uyy", DataType::Float64, "1", "Strain d u_y/d y, extension positive."));
    fields.push(field("uxy", DataType::Float64, "1", "Shear strain (d u_x/d y + d u_y/d x)/2."));
    fields.push(field(
        "rotation",
        DataType::Float64,
        "rad",
        "Rotation (d u_y/d x - d u_x/d y)/2, counter-clockwise.",
    ));
    fields.push(field(
        "flag",
        DataType::Utf8,
        "1",
        "ok, too_few, singular, no_neighbour or one_sided (a valid one-sided difference).",
    ));
    fields.push(field(
        "x_at",
        DataType::Float64,
        "m",
        "x the x-derivatives (uxx) refer to: box centre, or midpoint of the derivative stencil.",
    ));
    fields.push(field(
        "y_at",
        DataType::Float64,
        "m",
        "y the y-derivatives (uyy) refer to: box centre, or midpoint of the derivative stencil.",
    ));
    Arc::new(Schema::new(fields))
}

// ---------------------------------------------------------------------------------------------
// Reduced tables (see `crate::report::tables` for their rows)

/// Columns shared by both reduced tables, before the box columns.
fn key_fields() -> Vec<Field> {
    vec![
        field("group", DataType::Utf8, "1", "Manifest group."),
        field(
            "from_state",
            DataType::Utf8,
            "1",
            "Stress: the state; strain: the state the increment starts from.",
        ),
        field(
            "to_state",
            DataType::Utf8,
            "1",
            "Strain: the state the increment ends in; null for stress.",
        )
        .with_nullable(true),
        field("method", DataType::Utf8, "1", "stress, cambou, cundall, liao or derivative."),
        field(
            "component",
            DataType::Utf8,
            "1",
            "uxx, uyy, uxy, rotation (strain, extension positive); sxx, syy, sxy, syx (stress \
             in N/m, compression negative), solid_fraction.",
        ),
    ]
}

/// Statistics columns shared by both tables.
fn stat_fields() -> Vec<Field> {
    vec![
        field(
            "mean",
            DataType::Float64,
            "component",
            "Mean over the replicas with a finite value; unit of the component (1, rad or N/m).",
        ),
        field("sem", DataType::Float64, "component", "Standard error sd/sqrt(n); NaN if n < 2."),
        field("n", DataType::UInt32, "1", "Replicas contributing."),
    ]
}

/// Schema of `reduced/fields.parquet`: one row per (group, method, from_state, to_state,
/// component, iy, ix); `to_state` is the one nullable column (null for stress).
pub fn fields_schema() -> SchemaRef {
    let mut f = key_fields();
    f.push(field("ix", DataType::Int32, "1", "Box column; 0 is centred on the pile axis."));
    f.push(field("iy", DataType::Int32, "1", "Box row; 0 sits on the floor top."));
    f.push(field("x", DataType::Float64, "m", "Box centre x (pile axis at x = 0)."));
    f.push(field("y", DataType::Float64, "m", "Box centre y."));
    for (n, d) in [
        ("x0", "Box left edge."),
        ("y0", "Box bottom edge."),
        ("x1", "Box right edge."),
        ("y1", "Box top edge."),
    ] {
        f.push(field(n, DataType::Float64, "m", d));
    }
    f.extend(stat_fields());
    Arc::new(Schema::new(f))
}

/// Schema of `reduced/profiles.parquet`: the bottom-row rows of `fields.parquet` with a
/// profile component.
pub fn profiles_schema() -> SchemaRef {
    let mut f = key_fields();
    f.push(field("ix", DataType::Int32, "1", "Box column of the bottom row; 0 on the axis."));
    f.push(field("x", DataType::Float64, "m", "Box centre x (pile axis at x = 0)."));
    f.extend(stat_fields());
    Arc::new(Schema::new(f))
}
