//! Robot config (`robots/<name>/robot.toml`): what the URDF doesn't say —
//! standing pose, PD gains, feet, base, nominal heights, fall thresholds.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Deserialize;

use super::model::RobotModel;

/// The tallest robot a config may describe, in metres (the H1-2 is 1.8 m).
pub const MAX_NOMINAL_HEIGHT: f64 = 5.0;

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    pub name: String,
    pub description: String,
    /// URDF path relative to this config file.
    pub urdf: PathBuf,
    pub base_link: String,
    /// Left foot first.
    pub foot_links: [String; 2],
    /// Pelvis height with the default pose and soles on the floor (m).
    pub nominal_pelvis_height: f64,
    /// Top of the head in the default pose (m).
    pub nominal_height: f64,
    pub fall: FallThresholds,
    /// Physics defaults that depend on the robot (absent: the built-in ones).
    #[serde(default)]
    pub physics: PhysicsDefaults,
    pub sole: Sole,
    /// First entry whose `match` is a substring of a joint name sets its pose and gains.
    pub joints: Vec<JointGroup>,
    /// Link-name substrings that put a link in a self-collision group.
    pub collision_groups: Vec<CollisionGroup>,
    /// Pairs of groups that collide with each other (adjacent links never do).
    pub self_collide: Vec<[String; 2]>,
    /// Gains the walking controller runs with.
    pub walking: WalkingGains,
    /// The documented valid range of each gait-style parameter (`[lo, hi]`).
    pub gait: GaitRanges,
    #[serde(default)]
    pub convert: Option<Convert>,
    /// Where this config was read from (set by [`RobotConfig::load`]).
    #[serde(skip)]
    pub path: PathBuf,
}

/// The stiffest PD gains a joint may run at (a leg joint's times walking's scales). The G1 with
/// every joint at kp 1000 (2000 walking) stood and walked until it fell as a robot
/// does; at kp 1500 (3000 walking) its first steps flung it at metres per second
/// (2026-12-24). kd up to 800 walking (100 x 8) stayed sound; the shipped robots
/// reach kp 600 and kd 56.
pub const MAX_KP: f64 = 2000.0;
pub const MAX_KD: f64 = 800.0;

/// Multiples of the `[[joints]]` gains for the leg joints when walking.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WalkingGains {
    /// Joint-name substrings of the leg joints.
    pub legs: Vec<String>,
    pub kp_scale: f64,
    pub kd_scale: f64,
}

/// Valid range `[lo, hi]` of each `GaitStyle` parameter (control/walk.rs documents
/// the units). Every style inside is meant to be executable: `dldl check-controller
/// --sweep` draws styles uniformly from these boxes and reports how many survive.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GaitRanges {
    pub step_length: [f64; 2],
    pub stance_width: [f64; 2],
    pub step_height: [f64; 2],
    pub body_height: [f64; 2],
    pub torso_pitch: [f64; 2],
    pub arm_swing: [f64; 2],
    pub lateral_speed: [f64; 2],
    pub turn_rate: [f64; 2],
    pub step_duration: [f64; 2],
    pub double_support: [f64; 2],
}

impl GaitRanges {
    /// (name, range) in `GaitStyle` field order.
    pub fn named(&self) -> [(&'static str, [f64; 2]); 10] {
        [
            ("step_length", self.step_length),
            ("stance_width", self.stance_width),
            ("step_height", self.step_height),
            ("body_height", self.body_height),
            ("torso_pitch", self.torso_pitch),
            ("arm_swing", self.arm_swing),
            ("lateral_speed", self.lateral_speed),
            ("turn_rate", self.turn_rate),
            ("step_duration", self.step_duration),
            ("double_support", self.double_support),
        ]
    }
}

/// The solver substep counts a world may step with (robot.toml or `--iterations`).
pub const SOLVER_ITERATIONS: std::ops::RangeInclusive<usize> = 1..=64;

/// `[physics]`: what a command simulates this robot with unless told otherwise.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhysicsDefaults {
    /// Solver substeps per physics step (rapier's `num_solver_iterations`).
    pub solver_iterations: usize,
}

impl Default for PhysicsDefaults {
    /// 2 substeps: every robot walks with 2 (the G1 also with 1; README, "Physics").
    fn default() -> Self {
        Self { solver_iterations: 2 }
    }
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FallThresholds {
    /// The robot has fallen when its base is lower than this (m)...
    pub min_base_height: f64,
    /// ...or tilted more than this from upright (degrees).
    pub max_tilt_deg: f64,
}

/// The flat box sole under each foot link, in the foot link frame.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sole {
    /// Heel and toe x.
    pub x: [f64; 2],
    pub half_width: f64,
    /// z of the sole's underside.
    pub bottom: f64,
    pub thickness: f64,
    pub friction: f64,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointGroup {
    #[serde(rename = "match")]
    pub pattern: String,
    /// Standing pose (rad).
    #[serde(default)]
    pub q: f64,
    pub kp: f64,
    pub kd: f64,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CollisionGroup {
    pub name: String,
    #[serde(rename = "match")]
    pub patterns: Vec<String>,
}

/// How `dldl robot convert` made our URDF from the official one.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Convert {
    #[serde(default)]
    pub drop_subtrees: Vec<String>,
    /// Read the official meshes (false where they are missing or another robot's).
    #[serde(default = "yes")]
    pub use_meshes: bool,
    /// Hand-set shapes replacing the fitted ones of a link.
    #[serde(default)]
    pub shapes: Vec<ShapeOverride>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapeOverride {
    pub link: String,
    /// "box" (size = full edges), "capsule" / "cylinder" (size = [radius, length]) along z,
    /// "sphere" ([radius]), or "none" (the link gets no shapes).
    pub kind: String,
    #[serde(default)]
    pub size: Vec<f64>,
    #[serde(default)]
    pub xyz: [f64; 3],
    #[serde(default)]
    pub rpy: [f64; 3],
}

fn yes() -> bool {
    true
}

/// Per-joint values resolved against a model, in joint order.
#[derive(Clone, Debug)]
pub struct JointTable {
    pub q_default: Vec<f64>,
    pub kp: Vec<f64>,
    pub kd: Vec<f64>,
}

impl RobotConfig {
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read robot config {}", path.display()))?;
        let mut cfg: RobotConfig =
            toml::from_str(&text).with_context(|| format!("invalid robot config {}", path.display()))?;
        cfg.path = path.to_path_buf();
        cfg.validate().with_context(|| format!("invalid robot config {}", path.display()))?;
        Ok(cfg)
    }

    fn validate(&self) -> Result<()> {
        // A humanoid's, in metres: 1315 (millimetres) passed and walked as nonsense.
        if !(self.nominal_height.is_finite() && (0.1..=MAX_NOMINAL_HEIGHT).contains(&self.nominal_height)) {
            bail!("nominal_height {} m is not a robot height (0.1 to {MAX_NOMINAL_HEIGHT} m; in metres, not millimetres)", self.nominal_height);
        }
        if !(self.nominal_pelvis_height.is_finite() && self.nominal_pelvis_height > 0.0 && self.nominal_pelvis_height < self.nominal_height) {
            bail!("nominal_pelvis_height {} m must lie between 0 and nominal_height", self.nominal_pelvis_height);
        }
        let s = &self.sole;
        if !(s.x.iter().chain([&s.half_width, &s.bottom, &s.thickness, &s.friction]).all(|v| v.is_finite())) {
            bail!("sole: numbers must be finite");
        }
        if !(s.x[0] < s.x[1] && s.half_width > 0.0 && s.thickness > 0.0 && s.friction >= 0.0) {
            bail!("sole: need x[0] < x[1], positive half_width and thickness, friction >= 0");
        }
        // As a URDF shape's size (parry's contact queries fail on huge ones).
        let max = super::urdf::MAX_LINK_SIZE;
        if let Some(v) = s.x.iter().chain([&s.half_width, &s.bottom, &s.thickness]).find(|v| v.abs() > max) {
            bail!("sole: {v:e} m is past {max} m");
        }
        if !(self.fall.min_base_height.is_finite() && self.fall.min_base_height > 0.0 && self.fall.max_tilt_deg > 0.0 && self.fall.max_tilt_deg < 180.0) {
            bail!("fall: thresholds out of range");
        }
        if self.fall.min_base_height >= self.nominal_pelvis_height {
            bail!("fall: min_base_height {} m is not below nominal_pelvis_height {} m: the robot standing would count as fallen", self.fall.min_base_height, self.nominal_pelvis_height);
        }
        if !SOLVER_ITERATIONS.contains(&self.physics.solver_iterations) {
            bail!("physics: solver_iterations {} outside {SOLVER_ITERATIONS:?}", self.physics.solver_iterations);
        }
        for (i, g) in self.joints.iter().enumerate() {
            // The first entry that matches a joint sets it: one whose match holds an
            // earlier one's (the same, or "hip_pitch" after "hip") never would.
            if let Some(f) = self.joints[..i].iter().find(|f| g.pattern.contains(&f.pattern)) {
                let how = if f.pattern == g.pattern { "is given twice".to_string() } else { format!("comes after '{}'", f.pattern) };
                bail!("[[joints]] match '{}' {how}: every joint it matches is set by the earlier entry, so it never sets one", g.pattern);
            }
            if !([g.kp, g.kd, g.q].iter().all(|v| v.is_finite()) && g.kp >= 0.0 && g.kd >= 0.0) {
                bail!("joint group '{}': gains must be finite and >= 0, and q finite", g.pattern);
            }
        }
        let w = &self.walking;
        if !(w.kp_scale.is_finite() && w.kp_scale > 0.0 && w.kd_scale.is_finite() && w.kd_scale > 0.0) {
            bail!("walking: gain scales must be positive");
        }
        for o in self.convert.iter().flat_map(|c| &c.shapes) {
            if !o.size.iter().chain(&o.xyz).chain(&o.rpy).all(|v| v.is_finite()) {
                bail!("shape override for '{}': numbers must be finite", o.link);
            }
        }
        for (name, [lo, hi]) in self.gait.named() {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                bail!("gait.{name}: range [{lo}, {hi}] must be finite with lo <= hi");
            }
        }
        let positive = [("step_duration", self.gait.step_duration[0] > 0.1), ("stance_width", self.gait.stance_width[0] > 0.0), ("step_height", self.gait.step_height[0] >= 0.0), ("double_support", self.gait.double_support[0] >= 0.0 && self.gait.double_support[1] < 0.8)];
        for (name, ok) in positive {
            if !ok {
                bail!("gait.{name}: range outside what the walker accepts (step_duration > 0.1 s, stance_width > 0, step_height >= 0, double_support in [0, 0.8))");
            }
        }
        for pair in &self.self_collide {
            for g in pair {
                if !self.collision_groups.iter().any(|c| &c.name == g) {
                    bail!("self_collide names unknown group '{g}'");
                }
            }
        }
        Ok(())
    }

    pub fn urdf_path(&self) -> PathBuf {
        self.path.parent().unwrap_or(Path::new(".")).join(&self.urdf)
    }

    /// Standing pose and gains for each joint of `model`; every joint must be matched.
    pub fn joint_table(&self, model: &RobotModel) -> Result<JointTable> {
        let mut t = JointTable { q_default: Vec::new(), kp: Vec::new(), kd: Vec::new() };
        for j in &model.joints {
            let g = self
                .joints
                .iter()
                .find(|g| j.name.contains(&g.pattern))
                .with_context(|| format!("{}: no [[joints]] entry matches joint '{}'", self.path.display(), j.name))?;
            if g.q < j.lower || g.q > j.upper {
                bail!("{}: default q {} of '{}' is outside its limits [{}, {}]", self.path.display(), g.q, j.name, j.lower, j.upper);
            }
            // As the joint runs: a leg joint (`[walking].legs`) at the walking scales too.
            let w = &self.walking;
            let leg = w.legs.iter().any(|p| j.name.contains(p.as_str()));
            for (what, gain, scale, max, unit) in [("kp", g.kp, w.kp_scale, MAX_KP, "N m/rad"), ("kd", g.kd, w.kd_scale, MAX_KD, "N m s/rad")] {
                let walking = if leg { gain * scale.max(1.0) } else { gain };
                if walking > max {
                    let scaled = if leg && scale > 1.0 { format!(", {walking} walking ({scale}x)") } else { String::new() };
                    bail!(
                        "{}: joint '{}' (group '{}'): {what} {gain}{scaled} is past {max} {unit}, stiffer than the simulation steps (the G1 walking with kp 3000 was flung at metres per second)",
                        self.path.display(),
                        j.name,
                        g.pattern
                    );
                }
            }
            t.q_default.push(g.q);
            t.kp.push(g.kp);
            t.kd.push(g.kd);
        }
        Ok(t)
    }

    /// Self-collision group index (bit) of a link, if any.
    pub fn collision_group(&self, link: &str) -> Option<usize> {
        self.collision_groups.iter().position(|g| g.patterns.iter().any(|p| link.contains(p.as_str())))
    }
}

impl Convert {
    pub fn load_options(&self) -> super::urdf::LoadOptions {
        super::urdf::LoadOptions { drop_subtrees: self.drop_subtrees.clone(), use_meshes: self.use_meshes }
    }
}
