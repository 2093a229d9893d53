//! Every Arrow schema sandpile writes, in one place, with units and sign conventions.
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

/// Schema of `particles.parquet` (without provenance metadata).
pub fn particles_schema() -> SchemaRef {
    schema_of(PARTICLE_COLUMNS)
}

/// Schema of `contacts.parquet` (without provenance metadata).
pub fn contacts_schema() -> SchemaRef {
    schema_of(CONTACT_COLUMNS)
}
