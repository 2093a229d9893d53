//! One recorded state as VTK files: `particles.vtp` (polygons), `contacts.vtp` (force-chain
//! lines), `contact_points.vtp` (the contact points as a point cloud) and `boxes.vtp` (the RVE
//! boxes with box stress and strains).
//!
//! Units as in the Parquet tables: m, kg, N and N/m per unit depth, rad. Stresses count
//! compression negative; `pressure` = −(σ_xx + σ_yy)/2 is positive in compression.

use std::collections::BTreeMap;
use std::path::Path;

use arrow::array::{Array, AsArray, RecordBatch};
use arrow::datatypes::{Float64Type, Int32Type, UInt32Type};

use super::vtk::{CellKind, PolyData};
use super::ExportError;
use crate::analysis::particle_stress;
use crate::model::snapshot::StateSnapshot;

/// File of the particles of a state.
pub const PARTICLES_VTP: &str = "particles.vtp";
/// File of the contact lines of a state.
pub const CONTACTS_VTP: &str = "contacts.vtp";
/// File of the contact points of a state.
pub const CONTACT_POINTS_VTP: &str = "contact_points.vtp";
/// File of the RVE boxes of a state.
pub const BOXES_VTP: &str = "boxes.vtp";

/// The strain methods, in the order their arrays are written.
pub const STRAIN_METHODS: [&str; 4] = ["cambou", "cundall", "liao", "derivative"];

/// Pressure p = −(σ_xx + σ_yy)/2 of 2D stresses (N/m, positive in compression).
pub fn pressure(sxx: &[f64], syy: &[f64]) -> Vec<f64> {
    sxx.iter().zip(syy).map(|(a, b)| -0.5 * (a + b)).collect()
}

/// Writes `particles.vtp` of `state` to `path`: one polygon cell per particle with its true
/// corners, and cell arrays `id`, `fixed` (1 for floor polygons), `area` (m²), `mass` (kg),
/// `velocity` (m/s), `omega` (rad/s), `stress` (particle stress σ^p, N/m, 3×3), `pressure`
/// (N/m); with a `reference` state (pre), also `displacement` (m) and `rotation` (rad) since
/// the reference, NaN for particles the reference lacks.
pub fn write_particles(
    path: &Path,
    state: &StateSnapshot,
    reference: Option<&StateSnapshot>,
) -> Result<(), ExportError> {
    let p = &state.particles;
    let stress = particle_stress(state)
        .map_err(|e| ExportError::Inconsistent { path: path.to_owned(), problem: e.to_string() })?;
    let mut vtp = PolyData::new(CellKind::Polys);
    for k in 0..p.len() {
        let corners: Vec<u64> = p.vertices(k).map(|v| vtp.push_point(v.x, v.y)).collect();
        vtp.push_cell(&corners);
    }
    vtp.cell_scalars("id", p.id.clone());
    vtp.cell_scalars("fixed", p.fixed.iter().map(|&f| u8::from(f)).collect::<Vec<u8>>());
    vtp.cell_scalars("area", p.area.clone());
    vtp.cell_scalars("mass", p.mass.clone());
    vtp.cell_vectors("velocity", &p.vx, &p.vy);
    vtp.cell_scalars("omega", p.omega.clone());
    vtp.cell_tensors("stress", &stress.sxx, &stress.sxy, &stress.syx, &stress.syy);
    vtp.cell_scalars("pressure", pressure(&stress.sxx, &stress.syy));
    if let Some(pre) = reference {
        let rows: BTreeMap<u32, usize> =
            pre.particles.id.iter().enumerate().map(|(row, &id)| (id, row)).collect();
        let q = &pre.particles;
        let since = |k: usize, now: &[f64], then: &[f64]| {
            rows.get(&p.id[k]).map_or(f64::NAN, |&r| now[k] - then[r])
        };
        let dx: Vec<f64> = (0..p.len()).map(|k| since(k, &p.x, &q.x)).collect();
        let dy: Vec<f64> = (0..p.len()).map(|k| since(k, &p.y, &q.y)).collect();
        let dtheta: Vec<f64> = (0..p.len()).map(|k| since(k, &p.theta, &q.theta)).collect();
        vtp.cell_vectors("displacement", &dx, &dy);
        vtp.cell_scalars("rotation", dtheta);
    }
    vtp.write(path)
}

/// Writes `contacts.vtp` (one line cell per contact from the centre of mass of i to that of j;
/// points are the particles' centres with point array `id`) and `contact_points.vtp` (one
/// vertex cell per contact at its contact point s). Both carry, per contact (cell arrays in
/// the first, point arrays in the second): `i`, `j` (ids), `fn`, `fn_elastic`, `ft` (N),
/// `mu_eff` (1), `overlap_area` (m²), `force` (the force on j by i, N) and `normal` (unit,
/// from i to j).
pub fn write_contacts(
    lines_path: &Path,
    points_path: &Path,
    state: &StateSnapshot,
) -> Result<(), ExportError> {
    let p = &state.particles;
    let c = &state.contacts;
    let rows: BTreeMap<u32, u64> =
        p.id.iter().enumerate().map(|(row, &id)| (id, row as u64)).collect();
    let row_of = |id: u32| {
        rows.get(&id).copied().ok_or_else(|| ExportError::Inconsistent {
            path: lines_path.to_owned(),
            problem: format!("a contact names particle {id}, which the state does not hold"),
        })
    };
    let mut lines = PolyData::new(CellKind::Lines);
    for k in 0..p.len() {
        lines.push_point(p.x[k], p.y[k]);
    }
    lines.point_scalars("id", p.id.clone());
    let mut cloud = PolyData::new(CellKind::Verts);
    for k in 0..c.len() {
        lines.push_cell(&[row_of(c.i[k])?, row_of(c.j[k])?]);
        let point = cloud.push_point(c.sx[k], c.sy[k]);
        cloud.push_cell(&[point]);
    }
    lines.cell_scalars("i", c.i.clone());
    lines.cell_scalars("j", c.j.clone());
    cloud.point_scalars("i", c.i.clone());
    cloud.point_scalars("j", c.j.clone());
    for (name, values) in [
        ("fn", &c.fn_total),
        ("fn_elastic", &c.fn_elastic),
        ("ft", &c.ft),
        ("mu_eff", &c.mu_eff),
        ("overlap_area", &c.overlap_area),
    ] {
        lines.cell_scalars(name, values.clone());
        cloud.point_scalars(name, values.clone());
    }
    lines.cell_vectors("force", &c.fx, &c.fy);
    lines.cell_vectors("normal", &c.nx, &c.ny);
    cloud.point_vectors("force", &c.fx, &c.fy);
    cloud.point_vectors("normal", &c.nx, &c.ny);
    lines.write(lines_path)?;
    cloud.write(points_path)
}

/// The rows of `boxes.parquet` and `strain.parquet` that belong to one state.
#[derive(Debug, Clone, Default)]
pub struct StateBoxes {
    pub boxes: Option<RecordBatch>,
    pub strain: Option<RecordBatch>,
}

/// Writes `boxes.vtp`: one quadrilateral cell per RVE box of the state, with cell arrays `ix`,
/// `iy`, `n_particles`, `solid_fraction`, `stress` (box stress, N/m, 3×3; first index branch,
/// second force), `pressure` (N/m); and, where the state has strains from the reference, per
/// method m (cambou, cundall, liao, derivative): `strain_<m>` (symmetric strain, 3×3,
/// extension positive), `rotation_<m>` (rad) and `n_used_<m>` (NaN and 0 where the method
/// gave no value). Returns the number of boxes.
pub fn write_boxes(path: &Path, tables: &StateBoxes) -> Result<usize, ExportError> {
    let Some(boxes) = &tables.boxes else {
        return Err(ExportError::Inconsistent {
            path: path.to_owned(),
            problem: "no box rows for this state in the analysis".into(),
        });
    };
    let col = Columns { batch: boxes, path };
    let (x0, y0, x1, y1) = (col.f64("x0")?, col.f64("y0")?, col.f64("x1")?, col.f64("y1")?);
    let (ix, iy) = (col.i32("ix")?, col.i32("iy")?);
    let mut vtp = PolyData::new(CellKind::Polys);
    for k in 0..ix.len() {
        let a = vtp.push_point(x0[k], y0[k]);
        let b = vtp.push_point(x1[k], y0[k]);
        let c = vtp.push_point(x1[k], y1[k]);
        let d = vtp.push_point(x0[k], y1[k]);
        vtp.push_cell(&[a, b, c, d]);
    }
    let (sxx, sxy, syx, syy) = (col.f64("sxx")?, col.f64("sxy")?, col.f64("syx")?, col.f64("syy")?);
    vtp.cell_scalars("ix", ix.clone());
    vtp.cell_scalars("iy", iy.clone());
    vtp.cell_scalars("n_particles", col.u32("n_particles")?);
    vtp.cell_scalars("solid_fraction", col.f64("solid_fraction")?);
    vtp.cell_tensors("stress", &sxx, &sxy, &syx, &syy);
    vtp.cell_scalars("pressure", pressure(&sxx, &syy));
    if let Some(strain) = &tables.strain {
        let s = Columns { batch: strain, path };
        let (method, six, siy, n_used) =
            (s.string("method")?, s.i32("ix")?, s.i32("iy")?, s.u32("n_used")?);
        let (uxx, uyy, uxy, rot) =
            (s.f64("uxx")?, s.f64("uyy")?, s.f64("uxy")?, s.f64("rotation")?);
        for m in STRAIN_METHODS {
            let rows: BTreeMap<(i32, i32), usize> = (0..method.len())
                .filter(|&r| method[r] == m)
                .map(|r| ((six[r], siy[r]), r))
                .collect();
            if rows.is_empty() {
                continue;
            }
            let pick = |values: &[f64]| -> Vec<f64> {
                (0..ix.len())
                    .map(|k| rows.get(&(ix[k], iy[k])).map_or(f64::NAN, |&r| values[r]))
                    .collect()
            };
            let (a, b, c) = (pick(&uxx), pick(&uxy), pick(&uyy));
            vtp.cell_tensors(&format!("strain_{m}"), &a, &b, &b, &c);
            vtp.cell_scalars(&format!("rotation_{m}"), pick(&rot));
            let used: Vec<u32> = (0..ix.len())
                .map(|k| rows.get(&(ix[k], iy[k])).map_or(0, |&r| n_used[r]))
                .collect();
            vtp.cell_scalars(&format!("n_used_{m}"), used);
        }
    }
    let n = vtp.num_cells();
    vtp.write(path)?;
    Ok(n)
}

/// Typed access to the columns of a checked analysis batch.
pub(crate) struct Columns<'a> {
    pub batch: &'a RecordBatch,
    /// Names the file in errors.
    pub path: &'a Path,
}

impl Columns<'_> {
    fn column(&self, name: &str) -> Result<&dyn Array, ExportError> {
        self.batch.column_by_name(name).map(|c| c.as_ref()).ok_or_else(|| {
            ExportError::Inconsistent {
                path: self.path.to_owned(),
                problem: format!("missing column `{name}`"),
            }
        })
    }

    fn bad(&self, name: &str, want: &str) -> ExportError {
        ExportError::Inconsistent {
            path: self.path.to_owned(),
            problem: format!("column `{name}` is not {want}"),
        }
    }

    pub fn f64(&self, name: &str) -> Result<Vec<f64>, ExportError> {
        let a = self.column(name)?;
        let v = a.as_primitive_opt::<Float64Type>().ok_or_else(|| self.bad(name, "Float64"))?;
        Ok(v.values().to_vec())
    }

    pub fn i32(&self, name: &str) -> Result<Vec<i32>, ExportError> {
        let a = self.column(name)?;
        let v = a.as_primitive_opt::<Int32Type>().ok_or_else(|| self.bad(name, "Int32"))?;
        Ok(v.values().to_vec())
    }

    pub fn u32(&self, name: &str) -> Result<Vec<u32>, ExportError> {
        let a = self.column(name)?;
        let v = a.as_primitive_opt::<UInt32Type>().ok_or_else(|| self.bad(name, "UInt32"))?;
        Ok(v.values().to_vec())
    }

    pub fn string(&self, name: &str) -> Result<Vec<String>, ExportError> {
        let a = self.column(name)?;
        let v = a.as_string_opt::<i32>().ok_or_else(|| self.bad(name, "Utf8"))?;
        Ok(v.iter().map(|s| s.unwrap_or_default().to_owned()).collect())
    }
}
