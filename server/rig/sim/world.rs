//! The simulated world: beads in water over four coils, stepped in simulated time.
//!
//! Per sub-step of length h (a tick is split into sub-steps no longer than
//! `sim.max_substep_s`):
//!
//! 1. Coil currents follow their command with the L/R lag, exactly:
//!    I(t+h) = I_cmd + (I - I_cmd) e^{-h R/L}; the force uses the current at mid-step. The
//!    amplifier cannot deliver more than its limit, so the command saturates there (physics of
//!    the amplifier; the software driver refuses such commands before they get here).
//! 2. Each bead feels the coil force F = (m . grad) B at its position (see
//!    [`crate::physics::particle`]) and, when enabled, the induced dipole–dipole force of every
//!    other bead (the moments induced by the coil field; the small field of the neighbours on
//!    the moment itself is neglected).
//! 3. The water at each bead: the fluid drift, the steady surface flow at its position
//!    ([`super::disturbances`]) and, with `sim.hydrodynamic_coupling`, the water every other bead
//!    entrains as it moves through it (the Stokeslet far field, [`super::hydrodynamics`]).
//! 4. The bead moves by the exact Langevin step in that water: overdamped with its ~1 ms
//!    velocity time constant, stable at any h. Its drag is Stokes's with the water's viscosity
//!    (which falls as the coils warm the water, `[sim.thermal]`); a bead that has sunk
//!    (`[sim.floor]`) has the floor's drag and is held by its stiction.
//! 5. Beads do not overlap (contacts push them apart and cancel their approach velocity) and
//!    stop at the reservoir walls.
//!
//! Same seed and same sequence of steps and commands give the same world, bit for bit.

use std::sync::Arc;

use nalgebra::Vector2;
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

use super::disturbances::{LangevinStep, OrnsteinUhlenbeck, SurfaceFlow};
use super::hydrodynamics::{floor_drag_factor, floor_velocity, stokeslet_velocity, WaterHeating};
use crate::config::Config;
use crate::physics::particle::dipole_force;
use crate::physics::{superpose, BeadModel, Currents, FieldModel};

/// Independent random streams, so switching one source off leaves the others unchanged.
#[derive(Clone, Copy, Debug)]
pub enum Stream {
    Placement = 1,
    Drift = 2,
    Thermal = 3,
    Camera = 4,
    /// Camera timing: jitter and dropped frames.
    Timing = 5,
}

/// A generator for one stream of the master seed.
pub fn stream_rng(seed: u64, stream: Stream) -> Xoshiro256PlusPlus {
    Xoshiro256PlusPlus::seed_from_u64(seed ^ (stream as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

/// One bead and its true state.
#[derive(Clone, Debug)]
pub struct SimBead {
    pub model: BeadModel,
    pub position_m: Vector2<f64>,
    pub velocity_m_s: Vector2<f64>,
    /// The Langevin step last used, with the drag it was made for.
    step: Option<(f64, LangevinStep)>,
}

impl SimBead {
    pub fn new(model: BeadModel, position_m: Vector2<f64>) -> Self {
        SimBead {
            model,
            position_m,
            velocity_m_s: Vector2::zeros(),
            step: None,
        }
    }

    pub fn diameter_um(&self) -> f64 {
        self.model.radius_m * 2e6
    }
}

/// The water at the steered bead: see [`SimWorld::steered_medium`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SteeredMedium {
    /// The water's velocity at the bead [m/s].
    pub water_m_s: Vector2<f64>,
    /// The bead's drag over Stokes's drag in the model's water (1 in still, model water off
    /// the floor).
    pub drag_ratio: f64,
}

impl Default for SteeredMedium {
    fn default() -> Self {
        SteeredMedium {
            water_m_s: Vector2::zeros(),
            drag_ratio: 1.0,
        }
    }
}

/// The simulated rig's physical state.
pub struct SimWorld {
    time_s: f64,
    field: Arc<dyn FieldModel>,
    beads: Vec<SimBead>,
    commanded_a: Currents,
    /// Commands sent but not yet acting, with the time they act (`sim.timing`) [s].
    pending: std::collections::VecDeque<(f64, Currents)>,
    actuation_delay_s: f64,
    actual_a: Currents,
    coil_time_constant_s: f64,
    amplifier_limit_a: f64,
    drift: OrnsteinUhlenbeck,
    half_width_m: f64,
    max_substep_s: f64,
    brownian: bool,
    dipoles: bool,
    drift_rng: Xoshiro256PlusPlus,
    thermal_rng: Xoshiro256PlusPlus,
    /// The steady surface flow (`flow_*`).
    flow: SurfaceFlow,
    /// Each moving bead entrains the water at the others.
    hydrodynamic_coupling: bool,
    /// The steered bead (bead 0) lies on the floor: (drag factor, stiction [N]).
    floor: Option<(f64, f64)>,
    /// The coils warm the water (`[sim.thermal]`), and the coils' resistance [ohm].
    heating: Option<(WaterHeating, f64)>,
    /// Scratch per bead: force and moment.
    scratch: Vec<(Vector2<f64>, Vector2<f64>)>,
    /// Scratch per bead: the water's velocity there [m/s] and the bead's drag [N s/m].
    water: Vec<Vector2<f64>>,
    drag: Vec<f64>,
}

impl SimWorld {
    /// The configured world: the steered bead at the start position and the extra beads placed
    /// at random (seeded) inside `fov_m` = (min corner, max corner) of the camera's view.
    pub fn new(
        config: &Config,
        field: Arc<dyn FieldModel>,
        fov_m: (Vector2<f64>, Vector2<f64>),
    ) -> Self {
        let sim = &config.sim;
        let mut drift_rng = stream_rng(sim.seed, Stream::Drift);
        let drift = OrnsteinUhlenbeck::new(
            sim.disturbances.drift_sigma_um_s * 1e-6,
            sim.disturbances.drift_correlation_s,
            &mut drift_rng,
        );
        let main = BeadModel::new(&config.particle, &config.water, config.particle.diameter_um);
        let mut beads = vec![SimBead::new(
            main,
            Vector2::new(sim.start_x_um, sim.start_y_um) * 1e-6,
        )];
        let mut rng = stream_rng(sim.seed, Stream::Placement);
        for _ in 0..sim.extra_particles {
            let d_um = rng.random_range(sim.extra_diameter_min_um..=sim.extra_diameter_max_um);
            let model = BeadModel::new(&config.particle, &config.water, d_um);
            let position = place_apart(&beads, model.radius_m, fov_m, &mut rng);
            beads.push(SimBead::new(model, position));
        }
        SimWorld {
            time_s: 0.0,
            field,
            beads,
            commanded_a: Currents::ZERO,
            pending: std::collections::VecDeque::new(),
            actuation_delay_s: sim.timing.actuation_delay_frames / config.control_loop.rate_hz
                + sim.timing.processing_delay_s,
            actual_a: Currents::ZERO,
            coil_time_constant_s: config.coils.time_constant_s(),
            amplifier_limit_a: config.coils.max_current_a,
            drift,
            half_width_m: config.reservoir_half_width_m(),
            max_substep_s: sim.max_substep_s,
            brownian: sim.disturbances.brownian,
            dipoles: sim.dipole_interaction,
            drift_rng,
            thermal_rng: stream_rng(sim.seed, Stream::Thermal),
            flow: SurfaceFlow::new(&sim.disturbances),
            hydrodynamic_coupling: sim.hydrodynamic_coupling,
            floor: sim.floor.sunk.then(|| {
                (
                    floor_drag_factor(sim.floor.gap_um * 1e-6, main.radius_m),
                    sim.floor.stiction_n,
                )
            }),
            heating: sim
                .thermal
                .enabled
                .then(|| (WaterHeating::new(&sim.thermal), config.coils.resistance_ohm)),
            scratch: Vec::new(),
            water: Vec::new(),
            drag: Vec::new(),
        }
    }

    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    pub fn beads(&self) -> &[SimBead] {
        &self.beads
    }

    /// Move a bead (tests and scenario set-up). Its velocity is reset.
    pub fn place_bead(&mut self, index: usize, position_m: Vector2<f64>) {
        let bead = &mut self.beads[index];
        bead.position_m = position_m;
        bead.velocity_m_s = Vector2::zeros();
    }

    /// Replace the beads (tests and scenario set-up).
    pub fn set_beads(&mut self, beads: Vec<SimBead>) {
        self.beads = beads;
    }

    /// Current the amplifiers are told to drive; each saturates at the amplifier limit. It acts
    /// `sim.timing`'s delay later (at once by default).
    pub fn command(&mut self, currents: Currents) {
        let limit = self.amplifier_limit_a;
        let currents = Currents(currents.0.map(|i| {
            if i.is_finite() {
                i.clamp(-limit, limit)
            } else {
                0.0
            }
        }));
        if self.actuation_delay_s > 0.0 {
            self.pending
                .push_back((self.time_s + self.actuation_delay_s, currents));
        } else {
            self.commanded_a = currents;
        }
    }

    /// Zero the commands at once, dropping any still delayed (the safe stop of every exit path).
    pub fn command_off_now(&mut self) {
        self.pending.clear();
        self.commanded_a = Currents::ZERO;
    }

    pub fn commanded_currents(&self) -> Currents {
        self.commanded_a
    }

    /// The currents actually flowing now [A].
    pub fn actual_currents(&self) -> Currents {
        self.actual_a
    }

    /// Fluid drift velocity now [m/s].
    pub fn drift_velocity(&self) -> Vector2<f64> {
        self.drift.value()
    }

    /// The water's velocity at `p_m` without the beads' own entrainment: drift and surface
    /// flow [m/s].
    pub fn water_velocity_at(&self, p_m: Vector2<f64>) -> Vector2<f64> {
        self.drift.value() + self.flow.velocity(p_m)
    }

    /// The water's temperature above what the model assumes [K] (0 without `[sim.thermal]`).
    pub fn water_rise_k(&self) -> f64 {
        self.heating.as_ref().map_or(0.0, |(h, _)| h.rise_k)
    }

    /// The water's viscosity over the model's (1 without `[sim.thermal]`).
    pub fn viscosity_ratio(&self) -> f64 {
        self.heating
            .as_ref()
            .map_or(1.0, |(h, _)| h.viscosity_ratio())
    }

    /// The water the steered bead (bead 0) moved through in the last sub-step, as the twin had
    /// it (simulated truth; issue 25's honest limit speed): the water's velocity there (drift,
    /// surface flow and what the other beads entrain) and the bead's drag over Stokes's drag in
    /// the model's water (the warmed water's viscosity ratio times the floor's factor). Before
    /// the first step: the drift and surface flow, and the starting viscosity and floor.
    pub fn steered_medium(&self) -> SteeredMedium {
        let Some(bead) = self.beads.first() else {
            return SteeredMedium::default();
        };
        match (self.water.first(), self.drag.first()) {
            (Some(&water_m_s), Some(&drag)) => SteeredMedium {
                water_m_s,
                drag_ratio: drag / bead.model.drag_n_s_per_m,
            },
            _ => SteeredMedium {
                water_m_s: self.water_velocity_at(bead.position_m),
                drag_ratio: self.viscosity_ratio() * self.floor_drag_factor().unwrap_or(1.0),
            },
        }
    }

    /// The floor's drag factor on the steered bead, when it has sunk (`[sim.floor]`).
    pub fn floor_drag_factor(&self) -> Option<f64> {
        self.floor.map(|(f, _)| f)
    }

    pub fn field_model(&self) -> &Arc<dyn FieldModel> {
        &self.field
    }

    /// Advance by `dt_s` in sub-steps no longer than `max_substep_s`.
    pub fn step(&mut self, dt_s: f64) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        let n = (dt_s / self.max_substep_s).ceil().max(1.0) as usize;
        let h = dt_s / n as f64;
        for _ in 0..n {
            self.substep(h);
        }
    }

    fn substep(&mut self, h: f64) {
        // 0. Delayed commands whose time has come (to within rounding of the sub-steps).
        while let Some(&(due, c)) = self.pending.front() {
            if due > self.time_s + 1e-9 {
                break;
            }
            self.commanded_a = c;
            self.pending.pop_front();
        }
        // 1. Currents: exact first-order lag; mid-step value drives the force.
        let tau = self.coil_time_constant_s;
        let (half, full) = ((-0.5 * h / tau).exp(), (-h / tau).exp());
        let mut mid = Currents::ZERO;
        for k in 0..4 {
            let (c, a) = (self.commanded_a.0[k], self.actual_a.0[k]);
            mid.0[k] = c + (a - c) * half;
            self.actual_a.0[k] = c + (a - c) * full;
        }
        // 2. Forces.
        self.scratch.clear();
        for bead in &self.beads {
            let field = superpose(&self.field.coil_fields(bead.position_m), &mid);
            self.scratch.push((
                bead.model.magnetic_force(&field),
                bead.model.moment(field.b_t),
            ));
        }
        if self.dipoles {
            for i in 0..self.beads.len() {
                for j in i + 1..self.beads.len() {
                    let r = self.beads[j].position_m - self.beads[i].position_m;
                    let on_j = dipole_force(self.scratch[j].1, self.scratch[i].1, r);
                    self.scratch[j].0 += on_j;
                    self.scratch[i].0 -= on_j;
                }
            }
        }
        // 3. The water at each bead, and each bead's drag in it.
        let viscosity = match &mut self.heating {
            Some((heating, resistance_ohm)) => {
                let power_w: f64 = mid.0.iter().map(|i| *resistance_ohm * i * i).sum();
                let ratio = heating.viscosity_ratio();
                heating.step(h, power_w);
                ratio
            }
            None => 1.0,
        };
        let drift = self.drift.value();
        self.water.clear();
        self.drag.clear();
        for (k, bead) in self.beads.iter().enumerate() {
            self.water.push(if self.flow.is_still() {
                drift
            } else {
                drift + self.flow.velocity(bead.position_m)
            });
            let floor = match self.floor {
                Some((factor, _)) if k == 0 => factor,
                _ => 1.0,
            };
            self.drag
                .push(bead.model.drag_n_s_per_m * viscosity * floor);
        }
        self.add_contact_forces();
        if self.hydrodynamic_coupling {
            self.add_entrained_water();
        }
        // 4. Motion in the water.
        for (k, (bead, (force, _))) in self.beads.iter_mut().zip(&self.scratch).enumerate() {
            let drag = self.drag[k];
            let step = match bead.step {
                Some((c, s)) if s.h_s == h && c == drag => s,
                _ => {
                    let m = &bead.model;
                    let s = LangevinStep::new(
                        h,
                        // As 1 / velocity_time_constant_s(), bit for bit.
                        1.0 / (m.effective_mass_kg / drag),
                        crate::physics::particle::BOLTZMANN * m.temperature_k / drag,
                        self.brownian,
                    );
                    bead.step = Some((drag, s));
                    s
                }
            };
            let v_inf = match self.floor {
                Some((_, stiction_n)) if k == 0 => {
                    floor_velocity(*force + self.water[k] * drag, drag, stiction_n)
                }
                _ => self.water[k] + *force / drag,
            };
            step.apply(
                &mut bead.position_m,
                &mut bead.velocity_m_s,
                v_inf,
                &mut self.thermal_rng,
            );
        }
        self.drift.step(h, &mut self.drift_rng);
        // 5. Contacts and walls.
        self.resolve_contacts();
        for bead in &mut self.beads {
            let limit = self.half_width_m - bead.model.radius_m;
            for axis in 0..2 {
                let p = bead.position_m[axis];
                if p.abs() > limit {
                    bead.position_m[axis] = p.clamp(-limit, limit);
                    bead.velocity_m_s[axis] = 0.0;
                }
            }
        }
        self.time_s += h;
    }

    /// The water each bead entrains at the others (`sim.hydrodynamic_coupling`): bead j moves
    /// through its water at U_j = F_j / c_j and adds the Stokeslet far field
    /// u = (3 a_j / 4 r)(U_j + (U_j . r^) r^) at bead i, held at its contact value inside
    /// contact. First order in a / r: the entrained water's own drag on j is not fed back.
    fn add_entrained_water(&mut self) {
        let n = self.beads.len();
        let through: Vec<Vector2<f64>> = (0..n).map(|j| self.scratch[j].0 / self.drag[j]).collect();
        for i in 0..n {
            let mut u = Vector2::zeros();
            for (j, through_j) in through.iter().enumerate() {
                if i == j {
                    continue;
                }
                let (a, b) = (&self.beads[i], &self.beads[j]);
                u += stokeslet_velocity(
                    *through_j,
                    b.model.radius_m,
                    a.position_m - b.position_m,
                    a.model.radius_m + b.model.radius_m,
                );
            }
            self.water[i] += u;
        }
    }

    /// The normal force of every contact: beads touching (within 0.1 % of their radii) and
    /// driven together get equal and opposite forces that make their terminal velocities
    /// along the line of centres equal. Without it the contacts were only a projection of
    /// positions, and a pair of unequal beads pressed together by their dipoles propelled
    /// itself (each bead's inertial lag differs, so the projection never balanced): ~2 mm/s.
    fn add_contact_forces(&mut self) {
        let n = self.beads.len();
        for i in 0..n {
            for j in i + 1..n {
                let (a, b) = (&self.beads[i], &self.beads[j]);
                let Some((normal, _)) = contact(a, b, 1.001) else {
                    continue;
                };
                let (ca, cb) = (self.drag[i], self.drag[j]);
                let va = self.water[i] + self.scratch[i].0 / ca;
                let vb = self.water[j] + self.scratch[j].0 / cb;
                let closing = (va - vb).dot(&normal);
                if closing <= 0.0 {
                    continue;
                }
                let push = normal * closing / (1.0 / ca + 1.0 / cb);
                self.scratch[i].0 -= push;
                self.scratch[j].0 += push;
            }
        }
    }

    /// Push overlapping beads apart along their line of centres, each in proportion to the
    /// other's drag (the pair's centre of drag stays), and cancel the velocity with which they
    /// approach by an impulse each in proportion to the other's mass (momentum stays).
    fn resolve_contacts(&mut self) {
        let n = self.beads.len();
        for i in 0..n {
            for j in i + 1..n {
                let (a, b) = (&self.beads[i], &self.beads[j]);
                let Some((normal, overlap)) = contact(a, b, 1.0) else {
                    continue;
                };
                let (ca, cb) = (self.drag[i], self.drag[j]);
                let share_a = cb / (ca + cb);
                let (ma, mb) = (a.model.effective_mass_kg, b.model.effective_mass_kg);
                let impulse_a = mb / (ma + mb);
                let approach = (a.velocity_m_s - b.velocity_m_s).dot(&normal).max(0.0);
                self.beads[i].position_m -= normal * overlap * share_a;
                self.beads[i].velocity_m_s -= normal * approach * impulse_a;
                self.beads[j].position_m += normal * overlap * (1.0 - share_a);
                self.beads[j].velocity_m_s += normal * approach * (1.0 - impulse_a);
            }
        }
    }
}

/// Beads `a` and `b` closer than `slack` times the sum of their radii: the unit normal from `a`
/// to `b` and their overlap [m] (negative within the slack, short of touching).
fn contact(a: &SimBead, b: &SimBead, slack: f64) -> Option<(Vector2<f64>, f64)> {
    let r = b.position_m - a.position_m;
    let d = r.norm();
    let touching = a.model.radius_m + b.model.radius_m;
    (d > 0.0 && d < touching * slack).then(|| (r / d, touching - d))
}

/// A random point in `fov` for a bead of `radius_m`, at least a bead diameter from the edge
/// and 100 um of clear water from every other bead; after many tries, the last candidate
/// (contacts then separate any overlap).
fn place_apart(
    beads: &[SimBead],
    radius_m: f64,
    fov: (Vector2<f64>, Vector2<f64>),
    rng: &mut impl Rng,
) -> Vector2<f64> {
    let margin = 2.0 * radius_m;
    let (lo, hi) = (fov.0.add_scalar(margin), fov.1.add_scalar(-margin));
    let mut candidate = Vector2::zeros();
    for _ in 0..1000 {
        candidate = Vector2::new(rng.random_range(lo.x..hi.x), rng.random_range(lo.y..hi.y));
        let clear = beads
            .iter()
            .all(|b| (b.position_m - candidate).norm() > b.model.radius_m + radius_m + 100e-6);
        if clear {
            break;
        }
    }
    candidate
}
