//! Particles as flat per-particle arrays (structure of arrays), including the Gear
//! predictor–corrector's scaled derivatives, and the per-contact history.

use serde::{Deserialize, Serialize};

/// Number of scaled derivatives the fifth-order Gear method keeps per coordinate (r0…r5).
pub const GEAR_ORDER: usize = 6;

/// Generalised coordinates of one particle: x (m), y (m), φ (rad).
pub type Coords = [f64; 3];

/// All particles, structure of arrays indexed by row. Rows are in id order (ids increase with
/// insertion and removal keeps the order) unless the engine has put them in spatial order
/// (`Simulation::set_row_sort`); what it hands out (snapshots, contact history) is in id order
/// either way.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Particles {
    /// Persistent id, unique (increasing with row unless the rows were put in spatial order).
    pub id: Vec<u32>,
    /// Immovable floor particle.
    pub fixed: Vec<bool>,
    /// Polygon area in m².
    pub area: Vec<f64>,
    /// Mass ρ·A in kg (per unit depth); a fixed particle's polygon mass (not used in dynamics).
    pub mass: Vec<f64>,
    /// Moment of inertia about the centre of mass, kg·m².
    pub inertia: Vec<f64>,
    /// 1/mass, 0 for fixed particles.
    pub inv_mass: Vec<f64>,
    /// 1/inertia, 0 for fixed particles.
    pub inv_inertia: Vec<f64>,
    /// Bounding radius about the centre of mass, m.
    pub radius: Vec<f64>,
    /// Start of each particle's body-frame vertices in `local_vertices`; length n + 1.
    pub vertex_offsets: Vec<u32>,
    /// Body-frame vertices (centroid at the origin, CCW), m.
    pub local_vertices: Vec<[f64; 2]>,
    /// Gear scaled derivatives: `gear[k][row]` = Δt^k/k! · d^k(x, y, φ)/dt^k, for the step
    /// `gear_dt` they were scaled with.
    pub gear: [Vec<Coords>; GEAR_ORDER],
}

impl Particles {
    /// Number of particles.
    pub fn len(&self) -> usize {
        self.id.len()
    }

    /// True when there are none.
    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }

    /// Body-frame vertices of row k.
    pub fn local_vertices_of(&self, k: usize) -> &[[f64; 2]] {
        &self.local_vertices[self.vertex_offsets[k] as usize..self.vertex_offsets[k + 1] as usize]
    }

    /// Appends a particle at rest. The caller keeps ids increasing.
    #[allow(clippy::too_many_arguments)]
    pub fn push(
        &mut self,
        id: u32,
        fixed: bool,
        area: f64,
        mass: f64,
        inertia: f64,
        local_vertices: &[[f64; 2]],
        position: Coords,
        velocity_scaled: Coords,
    ) {
        debug_assert!(
            self.id.last().is_none_or(|&last| last != id),
            "ids must be unique (the caller hands out increasing ones)"
        );
        if self.vertex_offsets.is_empty() {
            self.vertex_offsets.push(0);
        }
        self.id.push(id);
        self.fixed.push(fixed);
        self.area.push(area);
        self.mass.push(mass);
        self.inertia.push(inertia);
        self.inv_mass.push(if fixed { 0.0 } else { 1.0 / mass });
        self.inv_inertia.push(if fixed { 0.0 } else { 1.0 / inertia });
        let radius =
            local_vertices.iter().map(|v| crate::math::hypot(v[0], v[1])).fold(0.0, f64::max);
        self.radius.push(radius);
        self.local_vertices.extend_from_slice(local_vertices);
        self.vertex_offsets.push(self.local_vertices.len() as u32);
        self.gear[0].push(position);
        self.gear[1].push(velocity_scaled);
        for k in 2..GEAR_ORDER {
            self.gear[k].push([0.0; 3]);
        }
    }

    /// Removes the rows for which `remove[row]` is true, keeping the order of the rest.
    pub fn retain_rows(&mut self, remove: &[bool]) {
        let kept: Vec<usize> = (0..self.len()).filter(|&k| !remove[k]).collect();
        self.select_rows(&kept);
    }

    /// True when the rows are in increasing id order.
    pub fn in_id_order(&self) -> bool {
        self.id.windows(2).all(|w| w[0] < w[1])
    }

    /// Puts the rows in the order `order` (new row r is old row `order[r]`, a permutation).
    pub fn permute(&mut self, order: &[usize]) {
        debug_assert_eq!(order.len(), self.len());
        self.select_rows(order);
    }

    /// Keeps the rows `rows`, in that order (new row r is old row `rows[r]`).
    fn select_rows(&mut self, rows: &[usize]) {
        fn pick<T: Copy>(v: &mut Vec<T>, rows: &[usize]) {
            *v = rows.iter().map(|&k| v[k]).collect();
        }
        pick(&mut self.id, rows);
        pick(&mut self.fixed, rows);
        for column in [
            &mut self.area,
            &mut self.mass,
            &mut self.inertia,
            &mut self.inv_mass,
            &mut self.inv_inertia,
            &mut self.radius,
        ] {
            pick(column, rows);
        }
        for g in self.gear.iter_mut() {
            pick(g, rows);
        }
        let mut offsets = vec![0u32];
        let mut verts = Vec::with_capacity(self.local_vertices.len());
        for &k in rows {
            verts.extend_from_slice(self.local_vertices_of(k));
            offsets.push(verts.len() as u32);
        }
        self.vertex_offsets = offsets;
        self.local_vertices = verts;
    }
}

/// History of one open contact, keyed by the ids of its pair (i < j).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ContactMemory {
    /// `(id_i << 32) | id_j`, the sort key.
    pub key: u64,
    /// Overlap area at the previous step, m² (for the normal damping's ΔA).
    pub area: f64,
    /// Cundall–Strack tangential spring force F∥* along t = ẑ×n, N/m.
    pub spring: f64,
}

/// Sort key of a contact between particles with ids a and b, in either order: `(lower << 32) |
/// higher` (rows need not be in id order, so a pair's row order may not be its id order).
#[inline(always)]
pub fn pair_key(id_a: u32, id_b: u32) -> u64 {
    let (lower, higher) = (id_a.min(id_b), id_a.max(id_b));
    ((lower as u64) << 32) | higher as u64
}
