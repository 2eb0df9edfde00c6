//! Robots: URDF -> [`RobotModel`], plus the per-robot config beside each URDF.

pub mod config;
pub mod convert;
pub mod inertia;
pub mod kinematics;
pub mod mesh;
pub mod model;
pub mod urdf;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

pub use config::{JointTable, RobotConfig};
pub use model::{Frame, Geom, Inertial, JointSpec, Link, RobotModel, Shape};

/// The robots shipped in `robots/`.
pub const ROBOTS: [&str; 2] = ["g1", "h1_2"];

/// `robots/` (overridable with `DLDL_ROBOTS`; see `fsutil::shipped`).
pub fn robots_dir() -> PathBuf {
    std::env::var_os("DLDL_ROBOTS")
        .map(PathBuf::from)
        .unwrap_or_else(|| crate::fsutil::shipped("robots"))
}

/// What loading a robot worked around (a missing mesh's proxy box, a floored
/// inertia), said once a process for each URDF: every command that simulates it
/// loads it, some many times (only `robot info` had said it).
fn warn_once(robot: &Robot) {
    use std::collections::BTreeSet;
    use std::sync::Mutex;
    static SAID: Mutex<BTreeSet<PathBuf>> = Mutex::new(BTreeSet::new());
    if robot.model.warnings.is_empty() {
        return;
    }
    let urdf = robot.config.urdf_path();
    if SAID.lock().unwrap_or_else(|p| p.into_inner()).insert(urdf.clone()) {
        for w in &robot.model.warnings {
            log::warn!("robot {} ({}): {w}", robot.config.name, urdf.display());
        }
    }
}

/// A robot ready to simulate: model, config and the per-joint table resolved against each other.
#[derive(Clone, Debug)]
pub struct Robot {
    pub model: RobotModel,
    pub config: RobotConfig,
    pub table: JointTable,
    /// Link indices of the left and right foot.
    pub feet: [usize; 2],
}

impl Robot {
    /// Loads `robots/<name>/robot.toml` and the URDF it names.
    pub fn by_name(name: &str) -> Result<Self> {
        let path = robots_dir().join(name).join("robot.toml");
        if !path.exists() {
            // A shipped name whose file is not found: the files, not the name, are missing
            // (a binary run outside its checkout).
            if ROBOTS.contains(&name) {
                // Where it looked is set by a variable, or not: the fix differs.
                let fix = match (std::env::var("DLDL_ROBOTS"), std::env::var("DLDL_HOME")) {
                    (Ok(dir), _) => format!("DLDL_ROBOTS is set to '{dir}': point it at a folder holding {name}/robot.toml (the checkout's robots/), or unset it"),
                    (_, Ok(home)) => format!("DLDL_HOME is set to '{home}': point it at the checkout, or unset it"),
                    _ => "run dldl in the checkout, or set DLDL_HOME to it (the shipped robots/, assets/ and scenes are read from there)".to_string(),
                };
                anyhow::bail!("robot '{name}': no {}; {fix}", path.display());
            }
            anyhow::bail!("unknown robot '{name}': no {} (shipped: {})", path.display(), ROBOTS.join(", "));
        }
        let robot = Self::from_config(&path)?;
        // Files, checkpoints and datasets are labelled with this name.
        anyhow::ensure!(robot.config.name == name, "{}: its name is '{}', but it is robot '{name}'s file", path.display(), robot.config.name);
        warn_once(&robot);
        Ok(robot)
    }

    pub fn from_config(path: &Path) -> Result<Self> {
        let config = RobotConfig::load(path)?;
        let urdf = config.urdf_path();
        let model = urdf::load(&urdf, &urdf::LoadOptions::default())?;
        Self::assemble(model, config)
    }

    /// The same robot with the leg gains the walking controller needs (`[walking]`).
    pub fn for_walking(&self) -> Self {
        let mut r = self.clone();
        let w = &self.config.walking;
        for (j, spec) in self.model.joints.iter().enumerate() {
            if w.legs.iter().any(|p| spec.name.contains(p.as_str())) {
                r.table.kp[j] *= w.kp_scale;
                r.table.kd[j] *= w.kd_scale;
            }
        }
        r
    }

    pub fn assemble(model: RobotModel, config: RobotConfig) -> Result<Self> {
        let ctx = || format!("robot config {} does not fit URDF {}", config.path.display(), model.source.display());
        let table = config.joint_table(&model).with_context(ctx)?;
        let find = |n: &str| model.link_index(n).with_context(|| format!("no link '{n}'")).with_context(ctx);
        let feet = [find(&config.foot_links[0])?, find(&config.foot_links[1])?];
        if find(&config.base_link)? != 0 {
            anyhow::bail!("base link '{}' is not the URDF root ({})", config.base_link, model.links[0].name);
        }
        // The soles, contacts and footsteps are those of two links apart from the base.
        if feet[0] == feet[1] || feet.contains(&0) {
            anyhow::bail!("{}: foot_links {:?} must be two links other than the base '{}'", config.path.display(), config.foot_links, config.base_link);
        }
        // A name that matches nothing is a typo that changes how the robot runs without a
        // word: `legs = ["nosuch"]` walked with standing gains and fell.
        let joint_names = || model.joints.iter().map(|j| j.name.as_str());
        if let Some(p) = config.walking.legs.iter().find(|p| !joint_names().any(|j| j.contains(p.as_str()))) {
            anyhow::bail!("{}: [walking] legs entry '{p}' matches no joint of {}", config.path.display(), model.source.display());
        }
        for g in &config.collision_groups {
            if let Some(p) = g.patterns.iter().find(|p| !model.links.iter().any(|l| l.name.contains(p.as_str()))) {
                anyhow::bail!("{}: collision group '{}': match '{p}' matches no link of {}", config.path.display(), g.name, model.source.display());
            }
        }
        Ok(Self { model, config, table, feet })
    }
}

