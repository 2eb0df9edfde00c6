//! The rapier world: one robot as a floating-base multibody, the floor, an optional
//! warehouse scene, PD actuation at physics rate and contact classification.
//!
//! This is the one stepping path: collection, evaluation, recording and the lab all
//! call [`Sim::set_targets`] then [`Sim::step_control`].

pub mod actuation;
mod build;
pub mod contact;
pub mod observation;
pub mod scene;

use std::sync::Arc;

use anyhow::{bail, Result};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rapier3d::prelude::*;

use crate::robot::config::SOLVER_ITERATIONS;
use crate::robot::Robot;
pub use build::TOUCH_DISTANCE;
pub use contact::{ContactPoint, Contacts, Other};
pub use scene::{Scene, SceneObject, Task};

/// Gravity (m/s²), along -z.
pub const GRAVITY: f64 = 9.81;

#[derive(Clone, Copy, Debug)]
pub struct SimParams {
    /// Physics step (s).
    pub dt: f64,
    /// Solver substeps per physics step (rapier's `num_solver_iterations`); `None`:
    /// the robot's own (`[physics] solver_iterations` in robot.toml).
    pub iterations: Option<usize>,
    /// Control rate (Hz): targets change this often.
    pub control_hz: f64,
}

impl Default for SimParams {
    /// 5 ms / the robot's substeps (robot.toml `[physics]`: 1 for the G1, 2 for the H1-2) / 50 Hz
    /// (README, "Physics": the G1 walks as well with 1 substep, the H1-2 needs 2).
    fn default() -> Self {
        Self { dt: 0.005, iterations: None, control_hz: 50.0 }
    }
}

/// `x` as a message gives it: in exponent form when it is far from 1 (1e-320 printed
/// as 320 digits).
pub fn readable(x: f64) -> String {
    if x != 0.0 && x.is_finite() && !(1e-4..1e7).contains(&x.abs()) { format!("{x:e}") } else { x.to_string() }
}

/// A control rate (`--control-hz`) within [1, 10000] Hz.
pub fn check_control_hz(hz: f64) -> Result<()> {
    // A period under a second, and no shorter than the shortest physics step: 1e-320
    // had passed as positive, its period inf, and was blamed on --steps or --seconds.
    if !(hz.is_finite() && (1.0..=1e4).contains(&hz)) {
        bail!("--control-hz {}: the control rate must be within [1, 10000] Hz", readable(hz));
    }
    Ok(())
}

impl SimParams {
    pub fn validate(&self) -> Result<()> {
        // Named by their flags (`PhysicsArgs`), where every one of them comes from.
        if !(self.dt.is_finite() && self.dt >= 1e-4 && self.dt <= 0.02) {
            bail!("--dt {}: the physics step must be within [0.1 ms, 20 ms]", self.dt);
        }
        if let Some(n) = self.iterations.filter(|n| !SOLVER_ITERATIONS.contains(n)) {
            bail!("--iterations {n}: solver substeps must be within {SOLVER_ITERATIONS:?}");
        }
        check_control_hz(self.control_hz)?;
        let n = self.substeps_f();
        if (n - n.round()).abs() > 1e-6 || n.round() < 1.0 {
            bail!("--control-hz {}: its period, 1/{} s, is not a whole number of physics steps of --dt {} s", self.control_hz, self.control_hz, self.dt);
        }
        Ok(())
    }

    /// Solver substeps for `robot`: the explicit setting, else the robot's own.
    pub fn solver_iterations(&self, robot: &Robot) -> usize {
        self.iterations.unwrap_or(robot.config.physics.solver_iterations)
    }

    fn substeps_f(&self) -> f64 {
        1.0 / (self.control_hz * self.dt)
    }

    /// Physics steps per control step.
    pub fn substeps(&self) -> usize {
        self.substeps_f().round() as usize
    }
}

/// Why an episode can't go on.
#[derive(Clone, Debug, PartialEq)]
pub enum Fall {
    TooLow { height: f64 },
    Tilted { degrees: f64 },
    /// The base pose is not finite: the simulation blew up. Ended as a fall, not carried
    /// into the next step (whose NaN targets failed the whole collect or eval run).
    NotFinite,
}

impl std::fmt::Display for Fall {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Fall::TooLow { height } => write!(f, "base down to {height:.2} m"),
            Fall::Tilted { degrees } => write!(f, "tilted {degrees:.0}°"),
            Fall::NotFinite => write!(f, "the base pose is not finite (the simulation blew up)"),
        }
    }
}

/// A snapshot of everything a controller or logger reads, in f64 and world frame.
#[derive(Clone, Debug)]
pub struct SimState {
    pub time: f64,
    pub base: Isometry3<f64>,
    /// Base linear (origin) and angular velocity, world frame.
    pub base_linvel: Vector3<f64>,
    pub base_angvel: Vector3<f64>,
    pub q: Vec<f64>,
    pub qd: Vec<f64>,
    /// World pose of every link frame.
    pub link_poses: Vec<Isometry3<f64>>,
    /// Velocity of every link's centre of mass, world frame.
    pub link_com_vel: Vec<Vector3<f64>>,
}

pub struct Sim {
    pub robot: Arc<Robot>,
    pub scene: Option<Arc<Scene>>,
    pub params: SimParams,
    world: build::World,
    /// Current joint position targets (rad), joint order.
    targets: Vec<f64>,
    time: f64,
    steps: u64,
    /// Contacts over the last control period.
    contacts: Contacts,
    /// A push on the base in progress: force (N, world) and physics steps left.
    push: Option<(Vector3<f64>, u64)>,
}

impl Sim {
    pub fn new(robot: Arc<Robot>, scene: Option<Arc<Scene>>, params: SimParams) -> Result<Self> {
        params.validate()?;
        // Resolved here, so `sim.params` says what this world steps with.
        let params = SimParams { iterations: Some(params.solver_iterations(&robot)), ..params };
        let world = build::World::new(&robot, scene.as_deref(), &params)?;
        let links = robot.model.links.len();
        let mut sim = Self {
            targets: robot.table.q_default.clone(),
            robot,
            scene,
            params,
            world,
            time: 0.0,
            steps: 0,
            contacts: Contacts::new(links),
            push: None,
        };
        let q = sim.robot.table.q_default.clone();
        sim.reset(&Isometry3::identity(), &q)?;
        Ok(sim)
    }

    /// The robot in the warehouse (or, with `alone`, in just the task's zone) at the
    /// task's start, scene scaled to the robot's nominal height.
    pub fn at_task(robot: Arc<Robot>, scene_path: &std::path::Path, task: &str, alone: bool, params: SimParams) -> Result<Self> {
        let scene = Arc::new(Scene::load(scene_path, robot.config.nominal_height, alone.then_some(task))?);
        let start = scene.task(task)?.start;
        let mut sim = Sim::new(robot.clone(), Some(scene), params)?;
        sim.reset(&start, &robot.table.q_default)?;
        Ok(sim)
    }

    /// Puts the robot at `start` (x, y, yaw; z ignored) with joints `q` (clamped to the
    /// limits), soles on the floor, at rest.
    pub fn reset(&mut self, start: &Isometry3<f64>, q: &[f64]) -> Result<()> {
        let q = self.checked_joint_vector(q)?;
        let s = start.translation.vector;
        if !(s.iter().all(|v| v.is_finite()) && start.rotation.coords.iter().all(|v| v.is_finite())) {
            bail!("start pose {start:?} is not finite");
        }
        let base = self.standing_base_pose(start, &q)?;
        self.world.set_state(&self.robot, &base, &q);
        self.targets = q;
        self.time = 0.0;
        self.steps = 0;
        self.contacts.clear();
        self.push = None;
        Ok(())
    }

    /// Pushes the base: `impulse` (N·s, world frame) spread evenly over `duration` s
    /// from the next physics step on (rounded to whole steps, at least one).
    pub fn push(&mut self, impulse: Vector3<f64>, duration: f64) -> Result<()> {
        if !(impulse.iter().all(|v| v.is_finite()) && duration.is_finite() && duration >= 0.0) {
            bail!("push impulse {impulse:?} over {duration} s is not finite");
        }
        let steps = ((duration / self.params.dt).round() as u64).max(1);
        self.push = Some((impulse / (steps as f64 * self.params.dt), steps));
        Ok(())
    }

    /// Base pose that puts the lowest sole point of pose `q` 1 mm above the floor at `start`'s x, y, yaw.
    pub fn standing_base_pose(&self, start: &Isometry3<f64>, q: &[f64]) -> Result<Isometry3<f64>> {
        let model = &self.robot.model;
        if q.len() != model.joints.len() {
            bail!("{} joint positions for {} joints", q.len(), model.joints.len());
        }
        let (_, _, yaw) = start.rotation.euler_angles();
        let flat = Isometry3::from_parts(
            Translation3::new(start.translation.x, start.translation.y, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        );
        let poses = model.forward_kinematics(&flat, q);
        let lowest = self.robot.feet.iter().flat_map(|&f| {
            let p = poses[f];
            model.links[f].collisions.iter().flat_map(move |s| s.geom.sample_points().into_iter().map(move |c| (p * s.pose * c).z))
        });
        let lowest = lowest.fold(f64::INFINITY, f64::min);
        if !lowest.is_finite() {
            bail!("robot '{}' has no foot collision shapes", self.robot.config.name);
        }
        Ok(Isometry3::from_parts(Translation3::new(flat.translation.x, flat.translation.y, 0.001 - lowest), flat.rotation))
    }

    /// Sets joint position targets (rad, joint order), clamped to the joint limits.
    /// A non-finite target is an error and changes nothing.
    pub fn set_targets(&mut self, q: &[f64]) -> Result<()> {
        self.targets = self.checked_joint_vector(q)?;
        Ok(())
    }

    /// One finite value per joint, clamped to the joint's limits.
    fn checked_joint_vector(&self, q: &[f64]) -> Result<Vec<f64>> {
        let joints = &self.robot.model.joints;
        if q.len() != joints.len() {
            bail!("{} joint values for {} joints", q.len(), joints.len());
        }
        if let Some(i) = q.iter().position(|v| !v.is_finite()) {
            bail!("value for joint '{}' is {}", joints[i].name, q[i]);
        }
        Ok(q.iter().zip(joints).map(|(v, j)| v.clamp(j.lower, j.upper)).collect())
    }

    pub fn targets(&self) -> &[f64] {
        &self.targets
    }

    /// One physics step: PD torques, rapier step, contact classification.
    pub fn step_physics(&mut self) {
        let force = match &mut self.push {
            Some((f, left)) if *left > 0 => {
                *left -= 1;
                *f
            }
            _ => Vector3::zeros(),
        };
        if matches!(self.push, Some((_, 0))) {
            self.push = None;
        }
        self.world.set_base_force(&force);
        self.world.actuate(&self.robot, &self.targets);
        self.world.step();
        self.steps += 1;
        self.time = self.steps as f64 * self.params.dt;
        self.world.classify_contacts(&mut self.contacts, &self.robot, self.params.dt);
    }

    /// One control period; contacts accumulate over its physics steps.
    pub fn step_control(&mut self) -> &Contacts {
        self.contacts.clear();
        for _ in 0..self.params.substeps() {
            self.step_physics();
        }
        &self.contacts
    }

    pub fn contacts(&self) -> &Contacts {
        &self.contacts
    }

    pub fn time(&self) -> f64 {
        self.time
    }

    pub fn state(&self) -> SimState {
        self.world.state(&self.robot, self.time)
    }

    /// What ends or marks an episode after a control step: a non-foot link touching the
    /// floor or scene (counted), and a fall (ends it). One rule for every loop.
    pub fn step_outcome(&self, state: &SimState, contacts: &Contacts) -> (bool, Option<Fall>) {
        (contacts.non_foot_with_scene(), self.fall(state))
    }

    /// Fall check on base height above the floor and tilt from upright.
    pub fn fall(&self, state: &SimState) -> Option<Fall> {
        let f = &self.robot.config.fall;
        let base = &state.base;
        // Compared below, NaN is neither low nor tilted.
        if !(base.translation.vector.iter().all(|v| v.is_finite()) && base.rotation.coords.iter().all(|v| v.is_finite())) {
            return Some(Fall::NotFinite);
        }
        let h = base.translation.z;
        if h < f.min_base_height {
            return Some(Fall::TooLow { height: h });
        }
        let tilt = tilt_degrees(&state.base);
        if tilt > f.max_tilt_deg {
            return Some(Fall::Tilted { degrees: tilt });
        }
        None
    }
}

/// Angle between a frame's z axis and world up (degrees).
pub fn tilt_degrees(pose: &Isometry3<f64>) -> f64 {
    let up = pose.rotation * Vector3::z();
    up.z.clamp(-1.0, 1.0).acos().to_degrees()
}

/// How rapier assembles the multibody mass matrix, process-wide. `Patched` (the default)
/// skips the Jacobian columns a link does not move with (vendor/rapier3d/README.md);
/// `Dense` is the published code. Both give the same bits; `dldl bench sim` times both.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum MassMatrix {
    Patched,
    Dense,
}

pub fn use_mass_matrix(m: MassMatrix) {
    rapier3d::prelude::Multibody::use_dense_mass_matrix(m == MassMatrix::Dense);
}
