//! Every Rerun entity path and timeline, declared in one place. (A blueprint's view
//! properties, `VIEW/EyeControls3D` and the like, are paths Rerun names itself:
//! `viz::layout` builds them from the view's path.)

/// Control steps since the start of the episode.
pub const STEP: &str = "step";
/// Simulated time (a duration timeline).
pub const SIM_TIME: &str = "sim_time";
/// The lab: control steps since it started, across episodes and resets.
pub const LAB_STEP: &str = "lab_step";
/// The blueprint's own timeline (Rerun's name; its view properties are logged at 0).
pub const BLUEPRINT_TIME: &str = "blueprint";

pub const WORLD: &str = "world";
pub const SCENE: &str = "world/scene";
pub const FLOOR: &str = "world/scene/floor";
pub const BASE_PLOTS: &str = "plots/base";
pub const JOINT_PLOTS: &str = "plots/joints";
pub const INFO: &str = "info";

pub fn scene_object(name: &str) -> String {
    format!("{SCENE}/{name}")
}

/// A link's shapes live under it (see [`link_shapes`]).
pub fn link(robot: &str, link: &str) -> String {
    format!("{WORLD}/robot/{robot}/{link}")
}

/// Shapes of one kind (`boxes`, `cylinders`, `capsules`, `spheres`) under a link, drawn
/// in the link's transform frame ([`link_frame`]).
pub fn link_shapes(robot: &str, link: &str, kind: &str) -> String {
    format!("{}/{kind}", self::link(robot, link))
}

/// Carries every link's pose of one robot: per control step a Transform3D row for each
/// link, into its [`link_frame`] from this entity's parent frame (the world's). So a
/// step's whole pose goes in one chunk per batch of steps, and the viewer, which takes
/// in a few chunks per frame when the loop outruns it, never draws one link a batch
/// apart from the others (it did with an entity per link: docs/lab.md).
pub fn link_poses(robot: &str) -> String {
    format!("{WORLD}/robot/{robot}/link_poses")
}

/// The transform frame of one link.
pub fn link_frame(robot: &str, link: &str) -> String {
    format!("{robot}/{link}")
}

/// What its 3-D view tracks to follow it (`viz::follow`).
pub fn view_anchor(robot: &str) -> String {
    format!("{WORLD}/robot/{robot}/view_anchor")
}

pub fn contact_points(robot: &str) -> String {
    format!("{WORLD}/contacts/{robot}/points")
}

pub fn contact_forces(robot: &str) -> String {
    format!("{WORLD}/contacts/{robot}/forces")
}

pub fn com(robot: &str) -> String {
    format!("{WORLD}/robot/{robot}/com")
}

/// Planned footholds of the walking controller.
pub fn footsteps(robot: &str) -> String {
    format!("{WORLD}/robot/{robot}/footsteps")
}

/// Measured DCM and commanded CoP on the floor.
pub fn dcm(robot: &str) -> String {
    format!("{WORLD}/robot/{robot}/dcm_cop")
}

/// Measured centre of pressure (ZMP on flat floor) from the floor contacts.
pub fn zmp(robot: &str) -> String {
    format!("{WORLD}/robot/{robot}/zmp")
}

/// Convex hull of the floor contact points, on the floor.
pub fn support_polygon(robot: &str) -> String {
    format!("{WORLD}/robot/{robot}/support_polygon")
}

pub const VELOCITY_PLOTS: &str = "plots/velocity";

/// Commanded (`commanded`) or achieved over the last step (`achieved`) velocity, heading frame, `vx|vy`.
pub fn velocity(robot: &str, kind: &str, axis: &str) -> String {
    format!("{VELOCITY_PLOTS}/{robot}/{kind}/{axis}")
}

/// Every joint's position, one series per joint (named in a static `SeriesLines`).
pub fn joint_positions(robot: &str) -> String {
    format!("{JOINT_PLOTS}/{robot}")
}

/// Base linear (`linvel`) or angular (`angvel`) velocity, world frame: series x, y, z.
pub fn base_velocity(robot: &str, kind: &str) -> String {
    format!("{BASE_PLOTS}/{robot}/{kind}")
}

pub const HEIGHT_PLOTS: &str = "plots/height";

pub fn base_height(robot: &str) -> String {
    format!("{HEIGHT_PLOTS}/{robot}")
}

pub fn events() -> String {
    format!("{INFO}/events")
}

/// `dldl dataset info --plot`: each episode's mean base velocity.
pub const DATASET_VELOCITY_3D: &str = "dataset/velocity";
pub const DATASET_VELOCITY_XY: &str = "dataset/velocity_xy";
pub const DATASET_VELOCITY_XZ: &str = "dataset/velocity_xz";

/// The descriptor's bounds drawn in one of the dataset's velocity views.
pub fn dataset_bounds(view: &str) -> String {
    format!("{view}/bounds")
}

/// Training iterations (init phase and Algorithm 1 together).
pub const TRAIN_STEP: &str = "train_step";
pub const TRAIN: &str = "train";

/// The training curves' groups, one view each: values of one scale together.
pub const TRAIN_GROUPS: [&str; 5] = ["loss", "critic", "weights", "posterior", "prior"];

/// A group's entity (a view's origin).
pub fn train_group(group: &str) -> String {
    format!("{TRAIN}/{group}")
}

/// One training curve, in its group of [`TRAIN_GROUPS`].
pub fn train_metric(column: &str) -> String {
    let group = match column {
        "loss_critic" | "advantage_mean" | "advantage_max" | "q_mean" => TRAIN_GROUPS[1],
        c if c.starts_with("loss_") => TRAIN_GROUPS[0],
        c if c.starts_with("w_") => TRAIN_GROUPS[2],
        // Tens to hundreds of nats where the posterior has left the prior: on its own
        // axis, not flattening the std and the MI estimate.
        "kl_prior" => TRAIN_GROUPS[4],
        _ => TRAIN_GROUPS[3],
    };
    format!("{}/{column}", train_group(group))
}

/// `dldl eval` / `dldl sweep`: per evaluation setting (task, row).
pub const EVAL: &str = "eval";
/// Control steps of an evaluation episode (the velocity profiles' timeline).
pub const EVAL_STEP: &str = "eval_step";

/// The archive of resolution `c` as a vx-vy heat map (best score over vz).
pub fn eval_archive(task: &str, row: &str, c: usize) -> String {
    format!("{EVAL}/{task}/{row}/archive/c{c}")
}

/// Histogram of survival steps.
pub fn eval_survival(task: &str, row: &str) -> String {
    format!("{EVAL}/{task}/{row}/survival")
}

/// Every evaluation's base velocity along `axis` (vx, vy, vz): a view's origin.
pub fn eval_velocities(task: &str, row: &str, axis: &str) -> String {
    format!("{EVAL}/{task}/{row}/velocity/{axis}")
}

/// Evaluation `index`'s base velocity along `axis`.
pub fn eval_velocity(task: &str, row: &str, index: usize, axis: &str) -> String {
    format!("{}/e{index}", eval_velocities(task, row, axis))
}

/// The latent z the policy is conditioned on, one series per dimension.
pub const LATENT_PLOTS: &str = "plots/latent";

pub fn latent(robot: &str) -> String {
    format!("{LATENT_PLOTS}/{robot}")
}

/// The latent library projected on its two principal directions (static), and each
/// robot's current latent on the same projection.
pub const LATENT_MAP: &str = "latent_map";
pub const LATENT_MAP_LIBRARY: &str = "latent_map/library";
/// Unseen corners around each robot's point ([`latent_map_margin`]): the viewer's
/// default bounds hold a lone point's centre only, so a point at their edge (a random
/// latent off the library) was drawn half outside the view.
pub const LATENT_MAP_MARGIN: &str = "latent_map/margin";
/// Unseen corners around the whole library ([`LATENT_MAP_MARGIN`]'s reason): the view's
/// default bounds leave a cloud's outlying tenth (past its mean +- 2 sigma) out.
pub const LATENT_MAP_LIBRARY_MARGIN: &str = "latent_map/margin/library";

pub fn latent_map_current(robot: &str) -> String {
    format!("{LATENT_MAP}/{robot}")
}

pub fn latent_map_margin(robot: &str) -> String {
    format!("{LATENT_MAP_MARGIN}/{robot}")
}

/// The fused action's split: Phi's mean weight (1: all Phi, 0: all pi) and the share of
/// the episode's steps so far that fell back to Phi.
pub const POE_PLOTS: &str = "plots/poe";

pub fn poe(robot: &str, series: &str) -> String {
    format!("{POE_PLOTS}/{robot}/{series}")
}

/// The suffix of the lab's second robot's entity name.
const SECOND: &str = "_b";

/// Entity name of the lab's second robot (the first keeps the robot's own name).
pub fn second_robot(robot: &str) -> String {
    format!("{robot}{SECOND}")
}

/// Whether entity name `name` is a lab's second robot's ([`second_robot`]).
pub fn is_second_robot(name: &str) -> bool {
    name.ends_with(SECOND)
}

/// Everything drawn for one robot in the 3-D view (for a view's contents).
pub fn robot_entities(robot: &str) -> [String; 2] {
    [format!("{WORLD}/robot/{robot}/**"), format!("{WORLD}/contacts/{robot}/**")]
}

/// One robot's per-step entities, parsed once: a control step logs ~50 entities and
/// building each path from a string every time was a measurable share of logging.
pub struct RobotPaths {
    pub link_poses: rerun::EntityPath,
    /// Each link's transform frame, in the model's link order (a clone shares the name).
    pub link_frames: Vec<rerun::components::TransformFrameId>,
    pub joints: rerun::EntityPath,
    pub linvel: rerun::EntityPath,
    pub angvel: rerun::EntityPath,
    pub height: rerun::EntityPath,
    pub contact_points: rerun::EntityPath,
    pub contact_forces: rerun::EntityPath,
    pub com: rerun::EntityPath,
    pub footsteps: rerun::EntityPath,
    pub zmp: rerun::EntityPath,
    pub support_polygon: rerun::EntityPath,
    pub dcm: rerun::EntityPath,
    /// Commanded vx, vy.
    pub commanded: [rerun::EntityPath; 2],
    /// Achieved vx, vy, vz.
    pub achieved: [rerun::EntityPath; 3],
    pub latent: rerun::EntityPath,
    pub latent_map: rerun::EntityPath,
    pub latent_map_margin: rerun::EntityPath,
    pub phi_share: rerun::EntityPath,
    /// The episode's steps so far that fell back to Phi, as a share (0..1, beside Phi's share).
    pub fallback_share: rerun::EntityPath,
    pub view_anchor: rerun::EntityPath,
}

impl RobotPaths {
    pub fn new<'a>(robot: &str, links: impl IntoIterator<Item = &'a str>) -> Self {
        let p = |s: String| rerun::EntityPath::from(s);
        Self {
            link_poses: p(link_poses(robot)),
            link_frames: links.into_iter().map(|l| rerun::components::TransformFrameId::new(&link_frame(robot, l))).collect(),
            joints: p(joint_positions(robot)),
            linvel: p(base_velocity(robot, "linvel")),
            angvel: p(base_velocity(robot, "angvel")),
            height: p(base_height(robot)),
            contact_points: p(contact_points(robot)),
            contact_forces: p(contact_forces(robot)),
            com: p(com(robot)),
            footsteps: p(footsteps(robot)),
            zmp: p(zmp(robot)),
            support_polygon: p(support_polygon(robot)),
            dcm: p(dcm(robot)),
            commanded: ["vx", "vy"].map(|a| p(velocity(robot, "commanded", a))),
            achieved: ["vx", "vy", "vz"].map(|a| p(velocity(robot, "achieved", a))),
            latent: p(latent(robot)),
            latent_map: p(latent_map_current(robot)),
            latent_map_margin: p(latent_map_margin(robot)),
            phi_share: p(poe(robot, "phi_share")),
            fallback_share: p(poe(robot, "fallback_share")),
            view_anchor: p(view_anchor(robot)),
        }
    }
}
