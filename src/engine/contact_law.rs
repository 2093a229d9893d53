//! The contact force law of the paper's appendix (SPEC §3): elastic normal force from the
//! overlap area, normal damping from its rate of change, and a Cundall–Strack tangential spring
//! with a Coulomb cap and tangential damping.

use crate::geometry::ContactFrame;
use crate::math::{cross, perp, Vec2};
use crate::model::params::Material;

/// Kinematics and inverse inertias of the two bodies of a contact (i, j). Velocities are the
/// ones at which forces are evaluated (the Gear predictor's); inverse values are 0 for a fixed
/// body.
#[derive(Debug, Clone, Copy)]
pub struct ContactBodies {
    pub v_i: Vec2,
    pub omega_i: f64,
    pub v_j: Vec2,
    pub omega_j: f64,
    pub inv_mass_i: f64,
    pub inv_mass_j: f64,
    pub inv_inertia_i: f64,
    pub inv_inertia_j: f64,
}

/// Constants of the law derived once from the material and the time step.
#[derive(Debug, Clone, Copy)]
pub struct ContactLaw {
    youngs_modulus: f64,
    normal_damping: f64,
    friction: f64,
    tangential_damping: f64,
    dt: f64,
}

/// Result of one contact evaluation. The force on j is `fn_total`·n + `ft`·t, on i its negative.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ContactForce {
    /// Elastic normal force Y·A/l, N/m.
    pub fn_elastic: f64,
    /// Elastic plus damping normal force (never attractive), N/m.
    pub fn_total: f64,
    /// Tangential force on j along t = ẑ×n, N/m.
    pub ft: f64,
    /// Force on j, N/m.
    pub force_on_j: Vec2,
    /// Torques about each body's centre of mass, N·m/m.
    pub torque_i: f64,
    pub torque_j: f64,
    /// Updated tangential spring F∥*(t+Δt), N/m (history for the next step).
    pub spring: f64,
}

impl ContactLaw {
    /// The law for a material at time step `dt` (s).
    pub fn new(material: &Material, dt: f64) -> Self {
        Self {
            youngs_modulus: material.youngs_modulus,
            normal_damping: material.normal_damping,
            friction: material.friction,
            tangential_damping: material.tangential_damping,
            dt,
        }
    }

    /// Normal damping coefficient γ·sqrt(Y·m⊥) of a pair, kg/s (m⊥ = 1/(1/m_i + 1/m_j), inverse
    /// masses in 1/kg, 0 for a fixed body): a constant of the pair, so the engine computes it
    /// once per neighbour-list rebuild.
    #[inline]
    pub fn normal_damping_coefficient(&self, inv_mass_i: f64, inv_mass_j: f64) -> f64 {
        self.normal_damping * (self.youngs_modulus / (inv_mass_i + inv_mass_j)).sqrt()
    }

    /// Evaluates the contact with overlap `area` (m²), its previous-step area `area_prev`
    /// (0 for a new contact) and stored spring `spring_prev`, in the frame `f`.
    #[inline]
    pub fn evaluate(
        &self,
        area: f64,
        area_prev: f64,
        spring_prev: f64,
        f: &ContactFrame,
        b: &ContactBodies,
    ) -> ContactForce {
        let damping = self.normal_damping_coefficient(b.inv_mass_i, b.inv_mass_j);
        self.evaluate_with_damping(area, area_prev, spring_prev, f, b, damping)
    }

    /// [`ContactLaw::evaluate`] with the pair's [`ContactLaw::normal_damping_coefficient`]
    /// given (the same bits).
    #[inline(always)]
    pub fn evaluate_with_damping(
        &self,
        area: f64,
        area_prev: f64,
        spring_prev: f64,
        f: &ContactFrame,
        b: &ContactBodies,
        normal_damping_coefficient: f64,
    ) -> ContactForce {
        let y = self.youngs_modulus;
        let l = f.char_length;
        // Normal: elastic Y·A/l; damping γ·sqrt(Y m⊥)·(ΔA/Δt)/l, never attractive on separation.
        let fn_elastic = y * area / l;
        let delta_area = area - area_prev;
        let damping_star = normal_damping_coefficient * delta_area / (self.dt * l);
        let damping = if delta_area >= 0.0 { damping_star } else { damping_star.max(-fn_elastic) };
        let fn_total = fn_elastic + damping;

        // Tangential: relative velocity of i with respect to j at the contact point along t.
        let vi = b.v_i + b.omega_i * perp(f.r_i);
        let vj = b.v_j + b.omega_j * perp(f.r_j);
        let v_t = (vi - vj).dot(&f.tangent);
        let cap = self.friction * fn_elastic.abs();
        let stiffness = (2.0 / 7.0) * y;
        let spring = (spring_prev + stiffness * v_t * self.dt).clamp(-cap, cap);
        let inv_m_tangent = b.inv_mass_i
            + b.inv_mass_j
            + f.r_i.norm_squared() * b.inv_inertia_i
            + f.r_j.norm_squared() * b.inv_inertia_j;
        let damping_t = self.tangential_damping * v_t * (stiffness / inv_m_tangent).sqrt();
        // Force on i is −clamp(F∥* + D∥)·t, opposing i's motion relative to j; j gets +.
        let ft = (spring + damping_t).clamp(-cap, cap);

        let force_on_j = fn_total * f.normal + ft * f.tangent;
        ContactForce {
            fn_elastic,
            fn_total,
            ft,
            force_on_j,
            torque_i: cross(f.r_i, -force_on_j),
            torque_j: cross(f.r_j, force_on_j),
            spring,
        }
    }
}
