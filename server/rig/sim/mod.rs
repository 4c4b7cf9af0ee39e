//! The digital twin: a physically faithful simulation of the coils, the beads and the camera,
//! behind the same [`Camera`] and [`CoilDriver`] seams as the real rig.
//!
//! One [`SimRig`] owns the simulated world; [`SimRig::camera`] and [`SimRig::coils`] hand out the
//! two halves the control loop holds, and [`SimHandle`] is the side door for tests and the
//! dashboard (ground truth, the marker-plate scene, injected faults). Each call to
//! [`Camera::next_frame`] advances the world by one loop period on simulated time, waits on the
//! clock (real time for the dashboard, no wait in virtual time) and renders the frame.

pub mod disturbances;
pub mod hydrodynamics;
pub mod renderer;
pub mod world;

use std::sync::{Arc, Mutex, MutexGuard};

use nalgebra::Vector2;
use rand::Rng;
use rand_xoshiro::Xoshiro256PlusPlus;

pub use renderer::{Disc, SyntheticCamera, Travel, TRAVEL_POINTS};
pub use world::{SimBead, SimWorld, SteeredMedium};

use super::{check_currents, Camera, Clock, CoilDriver, RigError};
use crate::config::{Config, MarkerPlateConfig};
use crate::frame::Frame;
use crate::physics::{Currents, FieldModelError};

/// What is under the microscope.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Scene {
    /// The reservoir with its beads.
    Particles,
    /// The calibration plate in place of the reservoir.
    MarkerPlate,
}

impl std::str::FromStr for Scene {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "particles" => Ok(Scene::Particles),
            "marker-plate" => Ok(Scene::MarkerPlate),
            other => Err(format!(
                "unknown scene `{other}`: use particles or marker-plate"
            )),
        }
    }
}

/// Faults the twin can be told to show, so tests cover the loop's fault handling.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SimFaults {
    /// Every `next_frame` fails with this error (a stalled or unplugged camera).
    pub camera: Option<RigError>,
    /// Every `apply` fails with this error (a serial cable pulled).
    pub coils: Option<RigError>,
    /// The next `next_frame` blocks this long on the wall clock before it goes on [ms] (a
    /// camera that hangs; clearing the faults ends the stall early).
    pub camera_stall_ms: Option<u64>,
    /// The next `apply` panics (a bug on the loop thread; tests of the crash path).
    pub coils_panic: bool,
}

struct Shared {
    world: SimWorld,
    scene: Scene,
    faults: SimFaults,
    /// Until when the camera hangs (wall clock).
    stall_until: Option<std::time::Instant>,
}

/// The simulated rig.
pub struct SimRig {
    shared: Arc<Mutex<Shared>>,
    renderer: Arc<SyntheticCamera>,
    marker_plate: MarkerPlateConfig,
    period_s: f64,
    max_current_a: f64,
    seed: u64,
    timing: crate::config::SimTimingConfig,
}

fn lock(shared: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    // A panic while holding the lock leaves plain data behind; keep going with it.
    shared.lock().unwrap_or_else(|e| e.into_inner())
}

impl SimRig {
    pub fn new(config: &Config) -> Result<SimRig, FieldModelError> {
        // The plant may differ from the controller's model (`[sim.plant]`).
        let (plant, field) = crate::config::plant(config)?;
        let renderer = SyntheticCamera::new(&config.camera, &config.sim.camera);
        let (lo, hi) = renderer
            .transform()
            .field_of_view_um(config.camera.width_px, config.camera.height_px);
        let world = SimWorld::new(&plant, field, (lo * 1e-6, hi * 1e-6));
        Ok(SimRig {
            shared: Arc::new(Mutex::new(Shared {
                world,
                scene: Scene::Particles,
                faults: SimFaults::default(),
                stall_until: None,
            })),
            renderer: Arc::new(renderer),
            marker_plate: config.sim.marker_plate.clone(),
            period_s: 1.0 / config.control_loop.rate_hz,
            max_current_a: config.coils.max_current_a,
            seed: config.sim.seed,
            timing: config.sim.timing.clone(),
        })
    }

    /// The camera half, paced by `clock`.
    pub fn camera(&self, clock: Box<dyn Clock>) -> SimCamera {
        SimCamera {
            shared: self.shared.clone(),
            renderer: self.renderer.clone(),
            marker_plate: self.marker_plate.clone(),
            clock,
            period_s: self.period_s,
            frames: 0,
            rng: world::stream_rng(self.seed, world::Stream::Camera),
            discs: Vec::new(),
            exposure_s: self.timing.exposure_s,
            jitter_s: self.timing.jitter_s,
            drop_fraction: self.timing.drop_fraction,
            timing_rng: world::stream_rng(self.seed, world::Stream::Timing),
            during_um: Vec::new(),
        }
    }

    /// The coil half.
    pub fn coils(&self) -> SimCoils {
        SimCoils {
            shared: self.shared.clone(),
            max_current_a: self.max_current_a,
        }
    }

    pub fn handle(&self) -> SimHandle {
        SimHandle {
            shared: self.shared.clone(),
            renderer: self.renderer.clone(),
        }
    }

    pub fn renderer(&self) -> &SyntheticCamera {
        &self.renderer
    }
}

/// The twin's camera.
pub struct SimCamera {
    shared: Arc<Mutex<Shared>>,
    renderer: Arc<SyntheticCamera>,
    marker_plate: MarkerPlateConfig,
    clock: Box<dyn Clock>,
    period_s: f64,
    frames: u64,
    rng: Xoshiro256PlusPlus,
    discs: Vec<Disc>,
    /// Exposure time (`sim.timing.exposure_s`) [s].
    exposure_s: f64,
    /// Standard deviation of the exposure instant about its nominal time (`sim.timing.jitter_s`)
    /// [s].
    jitter_s: f64,
    /// Share of frames exposed but never delivered (`sim.timing.drop_fraction`).
    drop_fraction: f64,
    timing_rng: Xoshiro256PlusPlus,
    /// Every bead's positions at the [`TRAVEL_POINTS`] instants of the exposure, instant by
    /// instant (bead k at instant i: `[i * beads + k]`), empty without an exposure [um].
    during_um: Vec<Vector2<f64>>,
}

impl Camera for SimCamera {
    /// The frame exposed at the next frame time, delivered at that time. It is computed
    /// *before* the wait: the coil currents cannot change until the frame is delivered (the
    /// loop applies currents and handles commands between frames, on its own thread), so the
    /// world stepped to the exposure time now is the world at that time. As with a real
    /// camera's readout, the render's duration (and its variation on a busy machine) then
    /// does not delay the frame or jitter the loop.
    ///
    /// With `sim.timing.jitter_s` the frame is exposed off its nominal time but carries the
    /// nominal timestamp; with `sim.timing.drop_fraction` a frame is exposed (the world moves on
    /// through it) and never delivered: the loop gets the next one, whose `seq` and timestamp
    /// show the gap, and the dropped one is never rendered.
    fn next_frame(&mut self) -> Result<Frame, RigError> {
        loop {
            self.stall();
            let due_s = (self.frames + 1) as f64 * self.period_s;
            let jitter_s = if self.jitter_s > 0.0 {
                let xi: f64 = self.timing_rng.sample(rand_distr::StandardNormal);
                (xi * self.jitter_s).clamp(-0.45 * self.period_s, 0.45 * self.period_s)
            } else {
                0.0
            };
            let deliver =
                self.drop_fraction <= 0.0 || self.timing_rng.random::<f64>() >= self.drop_fraction;
            let frame = self.expose(due_s + jitter_s, jitter_s, deliver);
            self.frames += 1;
            self.clock.wait_until_s(due_s);
            match frame {
                Ok(None) => continue,
                Ok(Some(frame)) => return Ok(frame),
                Err(e) => return Err(e),
            }
        }
    }
}

impl SimCamera {
    /// Hang while a stall is injected (polled, so that clearing the faults ends it).
    fn stall(&self) {
        loop {
            let until = lock(&self.shared).stall_until;
            let now = std::time::Instant::now();
            match until {
                Some(t) if now < t => {
                    std::thread::sleep((t - now).min(std::time::Duration::from_millis(5)))
                }
                _ => break,
            }
        }
    }

    /// Step the world to `time_s` and render what the camera sees then (`None`: a dropped
    /// frame, not rendered), timestamped `jitter_s` before that (its nominal time).
    fn expose(
        &mut self,
        time_s: f64,
        jitter_s: f64,
        deliver: bool,
    ) -> Result<Option<Frame>, RigError> {
        let timestamp_s = {
            let mut shared = lock(&self.shared);
            // The world keeps moving whether or not the camera works. With an exposure time,
            // where each bead was at equal steps of it is kept for its motion blur.
            let opens_s = (time_s - self.exposure_s).max(shared.world.time_s());
            let now = shared.world.time_s();
            shared.world.step(opens_s - now);
            self.during_um.clear();
            if opens_s < time_s {
                let last = TRAVEL_POINTS - 1;
                for k in 0..=last {
                    let at = opens_s + (time_s - opens_s) * k as f64 / last as f64;
                    let now = shared.world.time_s();
                    shared.world.step(at - now);
                    self.during_um
                        .extend(shared.world.beads().iter().map(|b| b.position_m * 1e6));
                }
            }
            let now = shared.world.time_s();
            shared.world.step(time_s - now);
            if let Some(fault) = shared.faults.camera.clone() {
                return Err(fault);
            }
            if !deliver {
                return Ok(None);
            }
            self.discs.clear();
            match shared.scene {
                Scene::Particles => {
                    let beads = shared.world.beads();
                    let exposed = self.during_um.len() == TRAVEL_POINTS * beads.len();
                    for (k, bead) in beads.iter().enumerate() {
                        let p_um = bead.position_m * 1e6;
                        let mut disc = self.renderer.bead_disc(p_um, bead.model.radius_m * 1e6);
                        if exposed && !self.during_um.is_empty() {
                            let t = self.renderer.transform();
                            disc.travel = Travel(std::array::from_fn(|i| {
                                t.rig_to_px(self.during_um[i * beads.len() + k]) - disc.centre_px
                            }));
                        }
                        self.discs.push(disc);
                    }
                }
                Scene::MarkerPlate => {
                    self.discs = self.renderer.marker_plate_discs(&self.marker_plate);
                }
            }
            shared.world.time_s() - jitter_s
        };
        let mut frame = Frame::filled(0, 0, 0);
        self.renderer
            .render(&self.discs, Some(&mut self.rng), &mut frame);
        frame.seq = self.frames;
        frame.timestamp_s = timestamp_s;
        Ok(Some(frame))
    }
}

/// The twin's coil amplifiers.
pub struct SimCoils {
    shared: Arc<Mutex<Shared>>,
    max_current_a: f64,
}

impl CoilDriver for SimCoils {
    fn apply(&mut self, currents: &Currents) -> Result<(), RigError> {
        check_currents(currents, self.max_current_a)?;
        let mut shared = lock(&self.shared);
        if shared.faults.coils_panic {
            shared.faults.coils_panic = false;
            drop(shared);
            panic!("injected: the twin's coil driver panicked");
        }
        if let Some(fault) = shared.faults.coils.clone() {
            return Err(fault);
        }
        shared.world.command(*currents);
        Ok(())
    }

    fn safe_off(&mut self) -> Result<(), RigError> {
        // Zeroing always reaches the simulated amplifiers, even under an injected fault, and
        // at once (no simulated actuation delay on the safe stop).
        lock(&self.shared).world.command_off_now();
        Ok(())
    }
}

/// Ground truth and controls of the twin, for tests and the dashboard.
#[derive(Clone)]
pub struct SimHandle {
    shared: Arc<Mutex<Shared>>,
    renderer: Arc<SyntheticCamera>,
}

/// A bead's true state, in the units of the wire.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, utoipa::ToSchema)]
pub struct BeadTruth {
    pub x_um: f64,
    pub y_um: f64,
    pub vx_um_s: f64,
    pub vy_um_s: f64,
    pub diameter_um: f64,
}

impl SimHandle {
    pub fn time_s(&self) -> f64 {
        lock(&self.shared).world.time_s()
    }

    pub fn beads(&self) -> Vec<BeadTruth> {
        lock(&self.shared)
            .world
            .beads()
            .iter()
            .map(|b| BeadTruth {
                x_um: b.position_m.x * 1e6,
                y_um: b.position_m.y * 1e6,
                vx_um_s: b.velocity_m_s.x * 1e6,
                vy_um_s: b.velocity_m_s.y * 1e6,
                diameter_um: b.diameter_um(),
            })
            .collect()
    }

    /// The currents flowing in the coils now [A].
    pub fn actual_currents(&self) -> Currents {
        lock(&self.shared).world.actual_currents()
    }

    /// Move bead `index` to (`x_um`, `y_um`) at rest.
    pub fn place_bead(&self, index: usize, x_um: f64, y_um: f64) {
        lock(&self.shared)
            .world
            .place_bead(index, Vector2::new(x_um, y_um) * 1e-6);
    }

    pub fn scene(&self) -> Scene {
        lock(&self.shared).scene
    }

    pub fn set_scene(&self, scene: Scene) {
        lock(&self.shared).scene = scene;
    }

    pub fn set_faults(&self, faults: SimFaults) {
        let mut shared = lock(&self.shared);
        shared.stall_until = faults
            .camera_stall_ms
            .map(|ms| std::time::Instant::now() + std::time::Duration::from_millis(ms));
        shared.faults = faults;
    }

    /// The camera hangs now (an injected stall that has not ended).
    pub fn camera_stalled(&self) -> bool {
        lock(&self.shared)
            .stall_until
            .is_some_and(|t| std::time::Instant::now() < t)
    }

    /// Run `f` on the world itself (scenario set-up in tests).
    pub fn with_world<R>(&self, f: impl FnOnce(&mut SimWorld) -> R) -> R {
        f(&mut lock(&self.shared).world)
    }

    pub fn renderer(&self) -> &SyntheticCamera {
        &self.renderer
    }
}

impl crate::rig::TwinExtras for SimHandle {
    fn set_scene(&self, scene: Scene) {
        SimHandle::set_scene(self, scene);
    }

    fn set_faults(&self, faults: SimFaults) {
        SimHandle::set_faults(self, faults);
    }

    fn truth(&self) -> Vec<BeadTruth> {
        self.beads()
    }
}
