//! Broad phase: a cell grid with a Verlet skin.
//!
//! Candidate pairs are those whose bounding circles come closer than the skin. The list stays
//! valid until some particle has moved more than half the skin since it was built: then no
//! pair outside the list can touch. Pairs are sorted by (row i, row j), i < j, so that every
//! later stage sees contacts in a fixed order whatever the thread count or rebuild history.
//! Cost per rebuild is linear in the particle count (counting sort into cells).

use crate::model::particles::Coords;

/// True when position `p` lies more than sqrt(`limit`) from `reference`, or is not finite (a
/// non-finite position asks for a rebuild, where it is caught).
#[inline(always)]
pub fn moved_beyond(p: &Coords, reference: &[f64; 2], limit: f64) -> bool {
    let (dx, dy) = (p[0] - reference[0], p[1] - reference[1]);
    let d2 = dx * dx + dy * dy;
    d2.is_nan() || d2 > limit
}

/// Verlet neighbour list over particle rows.
#[derive(Debug, Default, Clone)]
pub struct NeighbourList {
    /// Candidate pairs (row i, row j), i < j, sorted; never both fixed.
    pub pairs: Vec<(u32, u32)>,
    /// Positions at the last rebuild, for the displacement criterion.
    reference: Vec<[f64; 2]>,
    /// Skin the list was built with, m.
    skin: f64,
    /// False when the list must be rebuilt before use (particles added or removed).
    valid: bool,
    /// Rebuilds so far.
    pub rebuilds: u64,
    // Scratch of the cell sort, kept to avoid allocation.
    cell_of: Vec<u32>,
    cell_start: Vec<u32>,
    sorted: Vec<u32>,
    keys: Vec<u64>,
}

impl NeighbourList {
    /// Marks the list stale (after insertion or removal of particles).
    pub fn invalidate(&mut self) {
        self.valid = false;
    }

    /// True when the list must be rebuilt: it is stale, or a particle moved more than half
    /// the skin since the last rebuild. Also reports non-finite positions as a rebuild need
    /// (the caller checks finiteness separately).
    pub fn needs_rebuild(&self, positions: &[Coords]) -> bool {
        if !self.valid || self.reference.len() != positions.len() {
            return true;
        }
        let limit = 0.25 * self.skin * self.skin;
        positions.iter().zip(&self.reference).any(|(p, r)| moved_beyond(p, r, limit))
    }

    /// What [`NeighbourList::needs_rebuild`] compares, for a caller that checks the
    /// displacements itself while it has the positions at hand: the positions at the last
    /// rebuild and the squared displacement (m²) beyond which the list is stale; `None` when
    /// the list is stale anyway (or was built for another particle count `n`).
    pub fn displacement_check(&self, n: usize) -> Option<(&[[f64; 2]], f64)> {
        (self.valid && self.reference.len() == n)
            .then(|| (&self.reference[..], 0.25 * self.skin * self.skin))
    }

    /// Rebuilds the candidate list from scratch.
    pub fn rebuild(&mut self, positions: &[Coords], radius: &[f64], fixed: &[bool], skin: f64) {
        let n = positions.len();
        self.skin = skin;
        self.valid = true;
        self.rebuilds += 1;
        self.reference.clear();
        self.reference.extend(positions.iter().map(|p| [p[0], p[1]]));
        self.pairs.clear();
        if n < 2 {
            return;
        }
        let r_max = radius.iter().cloned().fold(0.0, f64::max);
        let (mut xmin, mut ymin, mut xmax, mut ymax) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for p in positions {
            xmin = xmin.min(p[0]);
            xmax = xmax.max(p[0]);
            ymin = ymin.min(p[1]);
            ymax = ymax.max(p[1]);
        }
        // Cells at least as wide as the largest interaction range, and not more cells than a
        // few per particle (a particle far from the rest must not blow up the grid).
        let mut cell = 2.0 * r_max + skin;
        let (w, h) = (xmax - xmin, ymax - ymin);
        let max_cells = (4 * n + 1024) as f64;
        if (w / cell + 1.0) * (h / cell + 1.0) > max_cells {
            cell = cell.max(((w * h) / max_cells).sqrt()).max(w / max_cells).max(h / max_cells);
        }
        let nx = ((w / cell) as usize + 1).max(1);
        let ny = ((h / cell) as usize + 1).max(1);
        let ncells = nx * ny;
        let inv = 1.0 / cell;
        self.cell_of.clear();
        self.cell_of.extend(positions.iter().map(|p| {
            let cx = (((p[0] - xmin) * inv) as usize).min(nx - 1);
            let cy = (((p[1] - ymin) * inv) as usize).min(ny - 1);
            (cy * nx + cx) as u32
        }));
        // Counting sort of particle rows by cell.
        self.cell_start.clear();
        self.cell_start.resize(ncells + 1, 0);
        for &c in &self.cell_of {
            self.cell_start[c as usize + 1] += 1;
        }
        for c in 0..ncells {
            self.cell_start[c + 1] += self.cell_start[c];
        }
        self.sorted.clear();
        self.sorted.resize(n, 0);
        {
            let mut fill = self.cell_start.clone();
            for (row, &c) in self.cell_of.iter().enumerate() {
                self.sorted[fill[c as usize] as usize] = row as u32;
                fill[c as usize] += 1;
            }
        }
        // Each particle looks at its own cell and the four "forward" neighbour cells.
        self.keys.clear();
        for cy in 0..ny {
            for cx in 0..nx {
                let c = cy * nx + cx;
                let own = self.cell_start[c] as usize..self.cell_start[c + 1] as usize;
                if own.is_empty() {
                    continue;
                }
                for a in own.clone() {
                    let i = self.sorted[a] as usize;
                    for b in a + 1..own.end {
                        let j = self.sorted[b] as usize;
                        push_if_close(&mut self.keys, i, j, positions, radius, fixed, skin);
                    }
                }
                let forward = [(1isize, 0isize), (-1, 1), (0, 1), (1, 1)];
                for (dx, dy) in forward {
                    let (ox, oy) = (cx as isize + dx, cy as isize + dy);
                    if ox < 0 || ox >= nx as isize || oy >= ny as isize {
                        continue;
                    }
                    let o = oy as usize * nx + ox as usize;
                    let other = self.cell_start[o] as usize..self.cell_start[o + 1] as usize;
                    for a in own.clone() {
                        let i = self.sorted[a] as usize;
                        for b in other.clone() {
                            let j = self.sorted[b] as usize;
                            push_if_close(&mut self.keys, i, j, positions, radius, fixed, skin);
                        }
                    }
                }
            }
        }
        self.keys.sort_unstable();
        self.pairs.extend(self.keys.iter().map(|&k| ((k >> 32) as u32, k as u32)));
    }
}

#[inline(always)]
fn push_if_close(
    keys: &mut Vec<u64>,
    i: usize,
    j: usize,
    positions: &[Coords],
    radius: &[f64],
    fixed: &[bool],
    skin: f64,
) {
    if fixed[i] && fixed[j] {
        return;
    }
    let (dx, dy) = (positions[j][0] - positions[i][0], positions[j][1] - positions[i][1]);
    let reach = radius[i] + radius[j] + skin;
    if dx * dx + dy * dy < reach * reach {
        let (a, b) = if i < j { (i, j) } else { (j, i) };
        keys.push(((a as u64) << 32) | b as u64);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::rng::SimRng;

    #[test]
    fn grid_finds_exactly_the_brute_force_pairs() {
        let mut rng = SimRng::from_seed_u64(7);
        let n = 600;
        let pos: Vec<Coords> =
            (0..n).map(|_| [rng.uniform_in(-0.3, 0.3), rng.uniform_in(0.0, 0.2), 0.0]).collect();
        let radius: Vec<f64> = (0..n).map(|_| rng.uniform_in(0.002, 0.005)).collect();
        let fixed: Vec<bool> = (0..n).map(|k| k % 10 == 0).collect();
        let skin = 0.001;
        let mut list = NeighbourList::default();
        list.rebuild(&pos, &radius, &fixed, skin);
        let mut brute = Vec::new();
        for i in 0..n {
            for j in i + 1..n {
                let d = ((pos[i][0] - pos[j][0]).powi(2) + (pos[i][1] - pos[j][1]).powi(2)).sqrt();
                if d < radius[i] + radius[j] + skin && !(fixed[i] && fixed[j]) {
                    brute.push((i as u32, j as u32));
                }
            }
        }
        assert!(!brute.is_empty());
        assert_eq!(list.pairs, brute);
        assert!(!list.needs_rebuild(&pos));
        let mut moved = pos.clone();
        moved[3][0] += 0.6 * skin;
        assert!(list.needs_rebuild(&moved));
    }

    #[test]
    fn a_far_away_particle_does_not_blow_up_the_grid() {
        let mut pos: Vec<Coords> = (0..100).map(|k| [k as f64 * 0.008, 0.0, 0.0]).collect();
        pos.push([0.0, 1.0e6, 0.0]);
        let radius = vec![0.004; pos.len()];
        let fixed = vec![false; pos.len()];
        let mut list = NeighbourList::default();
        list.rebuild(&pos, &radius, &fixed, 0.001);
        assert_eq!(list.pairs.len(), 99);
    }
}
