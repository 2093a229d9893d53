//! What the figures draw: the reduced rows and recorded states each figure reads, and what is
//! computed from them (orientations, extents, pressures, histograms) before any drawing.

use std::path::{Path, PathBuf};

use super::{MU_EFF_BINS, PRESSURE_QUANTILE};
use crate::analysis::particle_stress;
use crate::model::snapshot::StateSnapshot;
use crate::report::colour::{ColourMap, ColourScale};
use crate::report::rve::{ProfilePoint as P, RveGroup};
use crate::report::summary::{Eligibility, GroupSummary};
use crate::report::tables::FieldRow;
use crate::report::{Component, FieldMethod, ReportError, Result};
use crate::store::read_state;
use crate::store::schema::PARTICLE_STRESS_COLUMNS;
use crate::store::state::read_state_with_columns;

// ------------------------------------------------------------------------------------------
// Strain profiles (Figs. 6, 7)

/// The summary's eligibility rule for group `g`, on the reduced rows.
fn eligibility(g: &GroupSummary, rows: &[FieldRow]) -> Eligibility {
    let mine: Vec<&FieldRow> = rows.iter().filter(|r| r.group == g.group).collect();
    Eligibility::new(g.min_replicas, g.min_solid_fraction, &mine)
}

/// Orientation of a strain increment's profiles: the sign of Cundall's dip measure (or of the
/// first method that has one), −1 (the paper's −u_yy) when none has.
pub(super) fn strain_sign(g: &GroupSummary, from: &str, to: &str) -> i32 {
    let Some(s) = g.strains.iter().find(|s| s.from_state == from && s.to_state == to) else {
        return -1;
    };
    let sign_of = |m: FieldMethod| s.dip_uyy.iter().find(|d| d.method == m).map(|d| d.dip.sign);
    sign_of(FieldMethod::Cundall)
        .filter(|&v| v != 0)
        .or_else(|| s.dip_uyy.iter().map(|d| d.dip.sign).find(|&v| v != 0))
        .unwrap_or(-1)
}

/// One box of a plotted profile.
#[derive(Debug, Clone, Copy)]
pub(super) struct ProfilePoint {
    pub(super) ix: i32,
    /// Box centre, m.
    pub(super) x: f64,
    /// Oriented mean and its standard error (0 when unknown: no band).
    pub(super) value: f64,
    pub(super) band: f64,
}

/// Splits points (sorted by ix) into runs of consecutive box columns.
pub(super) fn runs(points: &[ProfilePoint]) -> Vec<&[ProfilePoint]> {
    let mut out = Vec::new();
    let mut start = 0;
    for k in 1..=points.len() {
        if k == points.len() || points[k].ix != points[k - 1].ix + 1 {
            out.push(&points[start..k]);
            start = k;
        }
    }
    out.retain(|r| !r.is_empty());
    out
}

/// What a strain-profile figure draws: the oriented bottom-row u_yy of each strain method.
pub(super) struct StrainProfile {
    /// The orientation of the values, ±1 (see [`strain_sign`]).
    pub(super) sign: f64,
    /// (ix, x, sign·mean, sem) of each method, eligible boxes only.
    pub(super) series: Vec<(FieldMethod, Vec<ProfilePoint>)>,
    /// Half a box side (0 when the group has no rows).
    pub(super) half: f64,
}

pub(super) fn strain_profile(
    g: &GroupSummary,
    rows: &[FieldRow],
    from: &str,
    to: &str,
) -> StrainProfile {
    let sign = f64::from(strain_sign(g, from, to));
    let eligible = eligibility(g, rows);
    // (ix, x, sign·mean, sem) of each method, eligible boxes only.
    let series: Vec<(FieldMethod, Vec<ProfilePoint>)> = FieldMethod::STRAINS
        .into_iter()
        .map(|m| {
            let pts = rows
                .iter()
                .filter(|r| {
                    r.group == g.group
                        && r.method == m
                        && r.from_state == from
                        && r.to_state.as_deref() == Some(to)
                        && r.component == Component::Uyy
                        && r.iy == 0
                        && eligible.ok(r)
                })
                .map(|r| ProfilePoint {
                    ix: r.ix,
                    x: r.x,
                    value: sign * r.mean,
                    band: if r.sem.is_finite() { r.sem } else { 0.0 },
                })
                .collect();
            (m, pts)
        })
        .collect();
    let half = rows.iter().find(|r| r.group == g.group).map_or(0.0, |r| 0.5 * (r.x1 - r.x0));
    StrainProfile { sign, series, half }
}

// ------------------------------------------------------------------------------------------
// Stress colour maps (Figs. 1–4) and field maps

/// Box spacing of a group's grid: x = ix·stride on the grid, so stride = x/ix for any ix ≠ 0;
/// the box side when no such box exists.
fn stride_of(rows: &[&FieldRow]) -> f64 {
    rows.iter()
        .filter(|r| r.ix != 0)
        .map(|r| r.x / f64::from(r.ix))
        .find(|s| s.is_finite() && *s > 0.0)
        .or_else(|| rows.first().map(|r| r.x1 - r.x0))
        .unwrap_or(1.0)
}

/// The box side of a map of boxes and the region [xlo, xhi] × [ylo, yhi] its boxes cover
/// (y from the floor or below), with fallbacks when there is no box.
pub(super) fn grid_extent(all: &[&FieldRow]) -> (f64, (f64, f64, f64, f64)) {
    let stride = stride_of(all);
    let (xlo, xhi, yhi) = all.iter().fold((f64::INFINITY, f64::NEG_INFINITY, 0.0f64), |a, r| {
        (a.0.min(r.x - 0.5 * stride), a.1.max(r.x + 0.5 * stride), a.2.max(r.y + 0.5 * stride))
    });
    let (xlo, xhi) = if xlo < xhi { (xlo, xhi) } else { (-1.0, 1.0) };
    let ylo = all.iter().map(|r| r.y - 0.5 * stride).fold(f64::INFINITY, f64::min);
    let ylo = if ylo.is_finite() { ylo.min(0.0) } else { 0.0 };
    let yhi = if yhi > ylo { yhi } else { ylo + 1.0 };
    (stride, (xlo, xhi, ylo, yhi))
}

/// What a stress colour-map figure draws: per panel its name, colour map and eligible boxes.
pub(super) struct StressMaps<'a> {
    pub(super) panels: Vec<(&'static str, ColourMap, Vec<&'a FieldRow>)>,
    /// Box side and region of [`grid_extent`].
    pub(super) stride: f64,
    pub(super) region: (f64, f64, f64, f64),
}

pub(super) fn stress_maps<'a>(
    g: &GroupSummary,
    rows: &'a [FieldRow],
    state: &str,
) -> StressMaps<'a> {
    let eligible = eligibility(g, rows);
    let of = |c: Component| -> Vec<&FieldRow> {
        rows.iter()
            .filter(|r| {
                r.group == g.group
                    && r.method == FieldMethod::Stress
                    && r.from_state == state
                    && r.component == c
                    && eligible.ok(r)
            })
            .collect()
    };
    let panels: Vec<(&'static str, ColourMap, Vec<&FieldRow>)> = [
        ("−σ_xx", ColourMap::Sequential, Component::Sxx),
        ("−σ_yy", ColourMap::Sequential, Component::Syy),
        ("−σ_xy", ColourMap::Diverging, Component::Sxy),
    ]
    .into_iter()
    .map(|(name, map, c)| (name, map, of(c)))
    .collect();
    let all: Vec<&FieldRow> = panels.iter().flat_map(|p| p.2.iter().copied()).collect();
    let (stride, region) = grid_extent(&all);
    StressMaps { panels, stride, region }
}

/// What a field-map figure draws: the boxes of the state whose stress rows are eligible.
pub(super) struct FieldMaps<'a> {
    /// Major principal stress axis tilt, mean μ_eff, fabric anisotropy and fabric angle.
    pub(super) tilt: Vec<&'a FieldRow>,
    pub(super) mu: Vec<&'a FieldRow>,
    pub(super) aniso: Vec<&'a FieldRow>,
    pub(super) angle: Vec<&'a FieldRow>,
    /// Box side and region of [`grid_extent`].
    pub(super) stride: f64,
    pub(super) region: (f64, f64, f64, f64),
    /// The largest anisotropy (a bar of full length), at least the smallest positive number.
    pub(super) a_max: f64,
}

pub(super) fn field_maps<'a>(g: &GroupSummary, rows: &'a [FieldRow], state: &str) -> FieldMaps<'a> {
    let eligible = eligibility(g, rows);
    // Eligibility by the box's stress rows (the solid fraction test of the state).
    let ok_box = |r: &FieldRow| {
        rows.iter().any(|s| {
            s.group == g.group
                && s.method == FieldMethod::Stress
                && s.from_state == state
                && s.component == Component::Syy
                && s.ix == r.ix
                && s.iy == r.iy
                && eligible.ok(s)
        })
    };
    let of = |m: FieldMethod, c: Component| -> Vec<&FieldRow> {
        rows.iter()
            .filter(|r| {
                r.group == g.group
                    && r.method == m
                    && r.from_state == state
                    && r.component == c
                    && r.mean.is_finite()
                    && ok_box(r)
            })
            .collect()
    };
    let tilt = of(FieldMethod::Stress, Component::MajorTilt);
    let mu = of(FieldMethod::Fabric, Component::MuEff);
    let aniso = of(FieldMethod::Fabric, Component::FabricAnisotropy);
    let angle = of(FieldMethod::Fabric, Component::FabricAngle);
    let all: Vec<&FieldRow> = tilt.iter().chain(&mu).chain(&aniso).copied().collect();
    let (stride, region) = grid_extent(&all);
    let a_max = aniso.iter().map(|r| r.mean).fold(0.0f64, f64::max).max(f64::MIN_POSITIVE);
    FieldMaps { tilt, mu, aniso, angle, stride, region, a_max }
}

// ------------------------------------------------------------------------------------------
// RVE-size convergence

/// A curve per box size: label, (x, value, error) points of two panels.
pub(super) type RveSeries = (String, Vec<(f64, f64, f64)>, Vec<(f64, f64, f64)>);

/// Per side: (label, −σ_yy points, oriented Cundall u_yy points), eligible boxes only.
pub(super) fn rve_series(r: &RveGroup) -> Vec<RveSeries> {
    r.sides
        .iter()
        .map(|s| {
            let pts = |v: &[P], f: f64| -> Vec<(f64, f64, f64)> {
                v.iter()
                    .filter(|p| p.eligible)
                    .map(|p| (p.x, f * p.mean, p.sem.unwrap_or(0.0)))
                    .collect()
            };
            let cundall = s.uyy.iter().find(|m| m.method == FieldMethod::Cundall);
            let c = cundall.map_or(Vec::new(), |m| m.points.clone());
            let sum: f64 = c.iter().filter(|p| p.eligible).map(|p| p.mean).sum();
            let sign = if sum >= 0.0 { 1.0 } else { -1.0 };
            (format!("L = {}·d", s.side_diameters), pts(&s.syy, -1.0), pts(&c, sign))
        })
        .collect()
}

// ------------------------------------------------------------------------------------------
// Pile picture

/// The `q`-quantile (0 ≤ q ≤ 1) of finite values, by sorting (NaN if none).
fn quantile(values: &[f64], q: f64) -> f64 {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// What a pile picture draws: one recorded state, its particles' pressures and its extent.
pub(super) struct Pile {
    pub(super) snap: StateSnapshot,
    /// The state's name (its directory's).
    pub(super) state: String,
    /// p = −(σ_xx + σ_yy)/2 of every particle.
    pub(super) pressure: Vec<f64>,
    /// Indices of the movable particles, and of the fixed ones drawn (the floor below them).
    pub(super) movable: Vec<usize>,
    pub(super) floor: Vec<usize>,
    /// Pressure colours, the top quantile clamped.
    pub(super) scale: ColourScale,
    /// Mean movable particle diameter (of the mean area), m.
    pub(super) diameter: f64,
    /// The region [xlo, xhi] × [ylo, yhi] drawn.
    pub(super) region: (f64, f64, f64, f64),
    /// The largest finite normal force.
    pub(super) fn_max: f64,
    /// (particle id, row), sorted by id.
    ids: Vec<(u32, usize)>,
}

impl Pile {
    /// The row of the particle with id `id`.
    pub(super) fn centre_of(&self, id: u32) -> Option<usize> {
        self.ids.binary_search_by_key(&id, |e| e.0).ok().map(|k| self.ids[k].1)
    }
}

pub(super) fn pile(state_dir: &Path) -> Result<Pile> {
    // σ^p_xx and σ^p_yy as the study stored them with the state; computed for a state stored
    // without them.
    let columns = [PARTICLE_STRESS_COLUMNS[0], PARTICLE_STRESS_COLUMNS[3]];
    let (snap, _meta, stored) = read_state_with_columns(state_dir, &columns)?;
    let (sxx, syy) = match <[Option<Vec<f64>>; 2]>::try_from(stored) {
        Ok([Some(sxx), Some(syy)]) => (sxx, syy),
        _ => {
            let stress = particle_stress(&snap).map_err(|source| ReportError::Analysis {
                what: format!("particle stress of {}", state_dir.display()),
                source,
            })?;
            (stress.sxx, stress.syy)
        }
    };
    let p = &snap.particles;
    let c = &snap.contacts;
    let pressure: Vec<f64> = (0..p.len()).map(|k| -0.5 * (sxx[k] + syy[k])).collect();
    let movable: Vec<usize> = (0..p.len()).filter(|&k| !p.fixed[k]).collect();
    let moving_pressure: Vec<f64> = movable.iter().map(|&k| pressure[k]).collect();
    let hi = quantile(&moving_pressure, PRESSURE_QUANTILE);
    let lo = moving_pressure.iter().copied().filter(|v| v.is_finite()).fold(0.0f64, f64::min);
    let scale =
        ColourScale::fit(ColourMap::Sequential, [lo, if hi.is_finite() { hi } else { 1.0 }]);

    // Extent: the movable particles, plus the floor below them.
    let mean_area = movable.iter().map(|&k| p.area[k]).sum::<f64>() / movable.len().max(1) as f64;
    let diameter = (4.0 * mean_area / std::f64::consts::PI).sqrt().max(f64::MIN_POSITIVE);
    let bounds = |rows: &mut dyn Iterator<Item = usize>| {
        rows.flat_map(|k| p.vertices(k).collect::<Vec<_>>())
            .fold((f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY), |b, v| {
                (b.0.min(v.x), b.1.max(v.x), b.2.min(v.y), b.3.max(v.y))
            })
    };
    let (mut xlo, mut xhi, _, mut yhi) = bounds(&mut movable.iter().copied());
    if xlo > xhi {
        (xlo, xhi, yhi) = (-1.0, 1.0, 1.0);
    }
    let (xlo, xhi) = (xlo - 2.0 * diameter, xhi + 2.0 * diameter);
    let near = |k: usize| p.x[k] >= xlo && p.x[k] <= xhi;
    let floor: Vec<usize> = (0..p.len()).filter(|&k| p.fixed[k] && near(k)).collect();
    let (_, _, floor_lo, _) = bounds(&mut floor.iter().copied());
    let ylo = if floor_lo.is_finite() { floor_lo } else { 0.0 } - diameter;
    let yhi = yhi + diameter;
    let state = state_dir.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let fn_max = c.fn_total.iter().copied().filter(|f| f.is_finite()).fold(0.0f64, f64::max);
    let mut ids: Vec<(u32, usize)> = p.id.iter().copied().zip(0..).collect();
    ids.sort_unstable();
    let region = (xlo, xhi, ylo, yhi);
    Ok(Pile { snap, state, pressure, movable, floor, scale, diameter, region, fn_max, ids })
}

// ------------------------------------------------------------------------------------------
// μ_eff histograms

/// Friction coefficient μ from a job's resolved parameters (`material.friction` anywhere in
/// the JSON), if present.
fn friction_of(params_json: &str) -> Option<f64> {
    fn find(v: &serde_json::Value) -> Option<f64> {
        let obj = v.as_object()?;
        if let Some(mu) = obj.get("material").and_then(|m| m.get("friction")) {
            return mu.as_f64();
        }
        obj.values().find_map(find)
    }
    find(&serde_json::from_str(params_json).ok()?)
}

/// What a μ_eff figure draws: the pooled μ_eff of every used job per state, and their
/// histograms.
pub(super) struct MuEff {
    /// Per state: name, mean gravity, the finite μ_eff values.
    pub(super) pooled: Vec<(String, Option<f64>, Vec<f64>)>,
    /// The friction coefficient of the first job that records one.
    pub(super) mu: Option<f64>,
    /// Upper end of the histogram range, and its bin width.
    pub(super) hi: f64,
    pub(super) width: f64,
    /// Probability density per bin, per state.
    pub(super) densities: Vec<Vec<f64>>,
    /// Top of the y axis.
    pub(super) ymax: f64,
}

pub(super) fn mu_eff(g: &GroupSummary, job_dirs: &[PathBuf]) -> Result<MuEff> {
    // Pooled μ_eff of every used job, per state.
    let mut pooled: Vec<(String, Option<f64>, Vec<f64>)> = Vec::new();
    let mut mu = None;
    for s in &g.states {
        let mut values = Vec::new();
        for dir in job_dirs {
            let state_dir = dir.join(&s.state);
            if !state_dir.join(crate::store::CONTACTS_FILE).exists() {
                continue;
            }
            let (snap, meta) = read_state(&state_dir)?;
            mu = mu.or_else(|| friction_of(&meta.params_json));
            values.extend(snap.contacts.mu_eff.iter().copied().filter(|v| v.is_finite()));
        }
        pooled.push((s.state.clone(), s.gravity.mean, values));
    }
    let top = pooled.iter().flat_map(|p| p.2.iter().copied()).fold(0.0f64, f64::max);
    let top = mu.unwrap_or(0.0).max(top);
    let hi = ((top * 20.0).ceil() / 20.0).max(0.05);
    let width = hi / MU_EFF_BINS as f64;
    let densities: Vec<Vec<f64>> = pooled
        .iter()
        .map(|(_, _, v)| {
            let mut counts = vec![0usize; MU_EFF_BINS];
            for &x in v {
                counts[((x / width) as usize).min(MU_EFF_BINS - 1)] += 1;
            }
            let n = v.len().max(1) as f64;
            counts.into_iter().map(|c| c as f64 / (n * width)).collect()
        })
        .collect();
    let ymax = densities.iter().flatten().copied().fold(0.0f64, f64::max);
    // Headroom for the legend in the upper right corner.
    let ymax = if ymax > 0.0 { ymax * 1.35 } else { 1.0 };
    Ok(MuEff { pooled, mu, hi, width, densities, ymax })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn helpers() {
        assert_eq!(friction_of(r#"{"spec":{"material":{"friction":0.54}}}"#), Some(0.54));
        let at = |ix| ProfilePoint { ix, x: 0.0, value: 0.0, band: 0.0 };
        let pts = [at(0), at(1), at(3)];
        assert_eq!(runs(&pts).iter().map(|r| r.len()).collect::<Vec<_>>(), [2, 1]);
        assert_eq!(quantile(&[3.0, 1.0, 2.0], 1.0), 3.0);
    }
}
