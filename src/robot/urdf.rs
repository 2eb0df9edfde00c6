//! URDF -> [`RobotModel`]: parse with urdf-rs, check the tree, merge every
//! fixed-jointed link (massive or not) into its parent, turn meshes into hull proxies.

use std::collections::{HashMap, HashSet};
use std::path::Path;

use anyhow::{bail, Context, Result};
use nalgebra::{Isometry3, Matrix3, Translation3, Unit, UnitQuaternion, Vector3};
use rapier3d_urdf::urdf_rs;

use super::inertia::{combine, equivalent_box, floor_principal, principal, MIN_PRINCIPAL_INERTIA};
use super::mesh;
use super::model::{Frame, Geom, Inertial, JointSpec, Link, RobotModel, Shape};

#[derive(Clone, Debug)]
pub struct LoadOptions {
    /// Links whose whole subtree is left out (e.g. the H1-2 hands).
    pub drop_subtrees: Vec<String>,
    /// Read mesh files; when false every mesh gets the inertia-equivalent proxy
    /// (for a URDF whose meshes are absent, or another robot's under the same names).
    pub use_meshes: bool,
}

impl Default for LoadOptions {
    fn default() -> Self {
        Self { drop_subtrees: Vec::new(), use_meshes: true }
    }
}

pub fn load(path: &Path, opts: &LoadOptions) -> Result<RobotModel> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read URDF {}", path.display()))?;
    let dir = path.parent().unwrap_or(Path::new("."));
    from_str(&text, dir, opts).with_context(|| format!("invalid URDF {}", path.display())).map(|mut m| {
        m.source = path.to_path_buf();
        m
    })
}

/// Parses URDF text; mesh paths resolve against `dir`.
pub fn from_str(text: &str, dir: &Path, opts: &LoadOptions) -> Result<RobotModel> {
    check_nesting(text)?;
    let robot = urdf_rs::read_from_string(text).map_err(|e| anyhow::anyhow!("malformed XML/URDF: {e}"))?;
    build(&robot, dir, opts)
}

/// A joint effort limit past this is said (N·m): no humanoid's joint comes near it.
const MAX_PLAUSIBLE_EFFORT: f64 = 1e4;

/// How deep a URDF's elements may nest: a robot's are 5 deep (robot, link, visual,
/// geometry, mesh). urdf-rs parses recursively, and 30 000 nested elements (a 210 kB
/// file) overflowed the stack: an abort that named no file.
const MAX_XML_DEPTH: usize = 64;

/// Refuses elements nested past [`MAX_XML_DEPTH`], read with quick-xml's streaming
/// reader (no recursion), and XML it cannot read.
fn check_nesting(text: &str) -> Result<()> {
    use quick_xml::events::Event;
    let mut reader = quick_xml::Reader::from_str(text);
    let mut depth = 0usize;
    loop {
        match reader.read_event() {
            Ok(Event::Start(e)) => {
                depth += 1;
                if depth > MAX_XML_DEPTH {
                    bail!("elements nested more than {MAX_XML_DEPTH} deep (at <{}>, byte {}): no robot's are", String::from_utf8_lossy(e.name().as_ref()), reader.buffer_position());
                }
            }
            Ok(Event::End(_)) => depth = depth.saturating_sub(1),
            Ok(Event::Eof) => return Ok(()),
            // Not passed on: urdf-rs reads with another parser, which takes some of what
            // quick-xml refuses (a nameless DOCTYPE), and past it the nesting went unseen.
            Err(e) => bail!("malformed XML at byte {}: {e}", reader.error_position()),
            Ok(_) => {}
        }
    }
}

fn pose(p: &urdf_rs::Pose) -> Result<Isometry3<f64>> {
    let [x, y, z] = p.xyz.0;
    let [r, pi, ya] = p.rpy.0;
    if ![x, y, z, r, pi, ya].iter().all(|v| v.is_finite()) {
        bail!("non-finite origin {:?} {:?}", p.xyz.0, p.rpy.0);
    }
    // A robot spans metres: an offset of 1e30 passes as finite, then every simulation
    // step turns NaN far from here.
    if let Some(v) = [x, y, z].into_iter().find(|v| v.abs() > MAX_LINK_SIZE) {
        bail!("origin offset {v} m is past {MAX_LINK_SIZE} m (xyz {:?})", p.xyz.0);
    }
    // URDF rpy: fixed-axis X, then Y, then Z, i.e. R = Rz(yaw) Ry(pitch) Rx(roll).
    Ok(Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(r, pi, ya)))
}

fn inertial(link: &urdf_rs::Link) -> Result<Inertial> {
    let i = &link.inertial.inertia;
    let m = link.inertial.mass.value;
    let vals = [m, i.ixx, i.ixy, i.ixz, i.iyy, i.iyz, i.izz];
    if !vals.iter().all(|v| v.is_finite()) || m < 0.0 {
        bail!("link '{}': invalid mass or inertia", link.name);
    }
    if m > MAX_LINK_MASS {
        bail!("link '{}': mass {m:e} kg is past {MAX_LINK_MASS} kg (a humanoid's link; a typo or not kilograms?)", link.name);
    }
    // A moment of inertia is never negative (singular ones are floored later: the
    // official hand links have them).
    if let Some((name, v)) = [("ixx", i.ixx), ("iyy", i.iyy), ("izz", i.izz)].into_iter().find(|(_, v)| *v < 0.0) {
        bail!("link '{}': inertia {name} = {v} is negative", link.name);
    }
    let local = Matrix3::new(i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz);
    check_physical(&link.name, &local)?;
    let frame = pose(&link.inertial.origin).with_context(|| format!("link '{}' inertial origin", link.name))?;
    let rot = frame.rotation.to_rotation_matrix();
    Ok(Inertial {
        mass: m,
        com: frame.translation.vector,
        inertia: rot.matrix() * local * rot.matrix().transpose(),
    })
}

/// A tensor no rigid body has is refused (the simulation took one and blew up in its
/// first step): a principal moment below zero, or two that sum to less than the third
/// (I1 + I2 >= I3 for any mass distribution). Within the floor's reach
/// ([`MIN_PRINCIPAL_INERTIA`]; the official hand links' 1e-7 moments) and 1 % of the
/// largest, it passes: rounding in a file.
fn check_physical(link: &str, inertia: &Matrix3<f64>) -> Result<()> {
    let (m, _) = principal(inertia);
    let moments = format!("principal moments {:.3e}, {:.3e}, {:.3e} kg·m²", m[0], m[1], m[2]);
    if m[0] < -MIN_PRINCIPAL_INERTIA {
        bail!("link '{link}': no rigid body has this inertia ({moments}: one is negative; check the products ixy, ixz, iyz)");
    }
    if m[0] + m[1] < m[2] - (0.01 * m[2]).max(MIN_PRINCIPAL_INERTIA) {
        bail!("link '{link}': no rigid body has this inertia ({moments}: the two smaller sum to less than the largest)");
    }
    Ok(())
}

/// The largest size a link's shape may have, or its mesh reach from the link's frame
/// (m): parry's contact query panicked on a mesh scaled by 1e20, and a humanoid's link
/// this large is a typo.
pub const MAX_LINK_SIZE: f64 = 10.0;

/// The smallest collision shape size taken (m): 0.1 mm, against the official URDFs'
/// smallest 5 mm; a point-sized shape (a scale of 1e-30) is a typo, not a part.
pub const MIN_LINK_SIZE: f64 = 1e-4;

/// The heaviest link taken (kg): the G1's pelvis is under 4 kg, a whole H1-2 about 70.
const MAX_LINK_MASS: f64 = 1e4;

fn geom(
    g: &urdf_rs::Geometry,
    dir: &Path,
    link: &urdf_rs::Link,
    use_meshes: bool,
    warnings: &mut Vec<String>,
) -> Result<Option<(Geom, Isometry3<f64>)>> {
    let positive = |v: f64, what: &str| -> Result<f64> {
        if v.is_finite() && (MIN_LINK_SIZE..=MAX_LINK_SIZE).contains(&v) {
            Ok(v)
        } else {
            bail!("link '{}': {what} must be {MIN_LINK_SIZE} to {MAX_LINK_SIZE} m, got {v}", link.name)
        }
    };
    let id = Isometry3::identity();
    Ok(Some(match g {
        urdf_rs::Geometry::Box { size } => {
            let s = size.0;
            for v in s {
                positive(v, "box size")?;
            }
            (Geom::Box { half: Vector3::new(s[0], s[1], s[2]) * 0.5 }, id)
        }
        urdf_rs::Geometry::Cylinder { radius, length } => (
            Geom::Cylinder { half_length: positive(*length, "cylinder length")? * 0.5, radius: positive(*radius, "cylinder radius")? },
            id,
        ),
        urdf_rs::Geometry::Capsule { radius, length } => (
            Geom::Capsule { half_length: positive(*length, "capsule length")? * 0.5, radius: positive(*radius, "capsule radius")? },
            id,
        ),
        urdf_rs::Geometry::Sphere { radius } => (Geom::Sphere { radius: positive(*radius, "sphere radius")? }, id),
        urdf_rs::Geometry::Mesh { filename, .. } if !use_meshes => {
            let proxy = proxy_box(link)?;
            let instead = if proxy.is_some() { "an inertia-equivalent box" } else { "no shape (massless link)" };
            warnings.push(format!("link '{}': mesh {filename} not read (meshes off); using {instead}", link.name));
            return Ok(proxy);
        }
        urdf_rs::Geometry::Mesh { filename, scale } => {
            let path = mesh::resolve(dir, filename);
            let scale = scale.as_ref().map(|s| s.0).unwrap_or([1.0; 3]);
            if !scale.iter().all(|s| s.is_finite() && *s > 0.0) {
                bail!("link '{}': mesh {filename} scale {scale:?} must be positive", link.name);
            }
            let mut unusable = |e: anyhow::Error| -> Result<Option<(Geom, Isometry3<f64>)>> {
                let proxy = proxy_box(link)?;
                let instead = if proxy.is_some() { "an inertia-equivalent box" } else { "no shape (massless link)" };
                warnings.push(format!("link '{}': mesh {} unusable ({e:#}); using {instead} instead", link.name, path.display()));
                Ok(proxy)
            };
            match mesh::load_stl_points(&path, scale) {
                Ok(points) if points.iter().all(|p| p.coords.amax() <= MAX_LINK_SIZE) => {
                    let span = (0..3).map(|k| points.iter().map(|p| p[k]).fold(f64::NEG_INFINITY, f64::max) - points.iter().map(|p| p[k]).fold(f64::INFINITY, f64::min)).fold(0.0, f64::max);
                    if span < MIN_LINK_SIZE {
                        bail!("link '{}': mesh {} at scale {scale:?} spans {span:e} m, under {MIN_LINK_SIZE} m", link.name, path.display());
                    }
                    if let Err(e) = mesh::check_solid(&path, &points) {
                        return unusable(e);
                    }
                    (Geom::Hull { points, source: path.clone() }, id)
                }
                Ok(_) => bail!("link '{}': mesh {} at scale {scale:?} reaches past {MAX_LINK_SIZE} m from the link", link.name, path.display()),
                Err(e) => return unusable(e),
            }
        }
    }))
}

/// The uniform box with the link's own mass and inertia, at its COM, along its principal axes.
fn proxy_box(link: &urdf_rs::Link) -> Result<Option<(Geom, Isometry3<f64>)>> {
    let ine = inertial(link)?;
    if ine.mass <= 0.0 {
        return Ok(None);
    }
    let (moments, axes) = principal(&ine.inertia);
    let edges = equivalent_box(ine.mass, &moments, 0.02);
    let rot = UnitQuaternion::from_matrix(&axes);
    Ok(Some((Geom::Box { half: edges * 0.5 }, Isometry3::from_parts(Translation3::from(ine.com), rot))))
}

fn build(robot: &urdf_rs::Robot, dir: &Path, opts: &LoadOptions) -> Result<RobotModel> {
    if robot.links.is_empty() {
        bail!("no <link> elements");
    }
    let mut by_name: HashMap<&str, &urdf_rs::Link> = HashMap::new();
    for l in &robot.links {
        if by_name.insert(l.name.as_str(), l).is_some() {
            bail!("duplicate link '{}'", l.name);
        }
    }
    let mut children: HashMap<&str, Vec<&urdf_rs::Joint>> = HashMap::new();
    let mut has_parent: HashSet<&str> = HashSet::new();
    let mut joint_names = HashSet::new();
    for j in &robot.joints {
        if !joint_names.insert(j.name.as_str()) {
            bail!("duplicate joint '{}'", j.name);
        }
        for end in [&j.parent.link, &j.child.link] {
            if !by_name.contains_key(end.as_str()) {
                bail!("joint '{}' names unknown link '{}'", j.name, end);
            }
        }
        if !has_parent.insert(j.child.link.as_str()) {
            bail!("link '{}' has two parent joints", j.child.link);
        }
        children.entry(j.parent.link.as_str()).or_default().push(j);
    }
    let roots: Vec<&str> = robot.links.iter().map(|l| l.name.as_str()).filter(|n| !has_parent.contains(n)).collect();
    let root = match roots.as_slice() {
        [r] => *r,
        [] => bail!("joints form a cycle: no root link"),
        many => bail!("more than one root link: {}", many.join(", ")),
    };
    for d in &opts.drop_subtrees {
        if !by_name.contains_key(d.as_str()) {
            bail!("cannot drop unknown link '{d}': this URDF's robot '{}' has no such link (another robot's URDF?)", robot.name);
        }
        if d == root {
            bail!("cannot drop the root link '{d}': it is the whole robot");
        }
    }

    let mut warnings = Vec::new();
    let mut links: Vec<Link> = Vec::new();
    let mut joints: Vec<(usize, JointSpec)> = Vec::new(); // (URDF order, spec)
    let mut frames: Vec<(String, Frame)> = Vec::new();
    let joint_order: HashMap<&str, usize> = robot.joints.iter().enumerate().map(|(i, j)| (j.name.as_str(), i)).collect();

    // Depth-first from the root: (urdf link, merged link index, pose of urdf link in merged link).
    let mut stack: Vec<(&str, Option<(usize, &urdf_rs::Joint)>)> = vec![(root, None)];
    while let Some((name, via)) = stack.pop() {
        let ul = by_name[name];
        let (link_idx, pose_in_link) = match via {
            None => {
                links.push(new_link(name, None, None));
                (0, Isometry3::identity())
            }
            Some((parent_frame_idx, joint)) => {
                let parent = frames[parent_frame_idx].1.clone();
                let origin = pose(&joint.origin).with_context(|| format!("joint '{}' origin", joint.name))?;
                match joint.joint_type {
                    urdf_rs::JointType::Fixed => (parent.link, parent.pose * origin),
                    urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => {
                        let axis = Vector3::from(joint.axis.xyz.0);
                        if !axis.iter().all(|v| v.is_finite()) || axis.norm() < 1e-9 {
                            bail!("joint '{}': axis {:?} is not a direction", joint.name, joint.axis.xyz.0);
                        }
                        let (lower, upper) = if matches!(joint.joint_type, urdf_rs::JointType::Continuous) {
                            (-std::f64::consts::PI, std::f64::consts::PI)
                        } else {
                            (joint.limit.lower, joint.limit.upper)
                        };
                        if !(lower.is_finite() && upper.is_finite() && lower <= upper) {
                            bail!("joint '{}': limits [{lower}, {upper}] are not an interval", joint.name);
                        }
                        let (effort, velocity) = (joint.limit.effort, joint.limit.velocity);
                        if !(effort.is_finite() && effort > 0.0 && velocity.is_finite() && velocity > 0.0) {
                            bail!("joint '{}': effort {effort} and velocity {velocity} limits must be positive", joint.name);
                        }
                        // Loadable, but likely a slip: said, not refused (the official
                        // models' widest is ±3.4 rad, their strongest 300 N·m).
                        if lower.abs().max(upper.abs()) > std::f64::consts::TAU {
                            warnings.push(format!("joint '{}': limits [{lower}, {upper}] rad reach past ±2π (given in degrees?)", joint.name));
                        } else if lower == upper {
                            warnings.push(format!("joint '{}': limits [{lower}, {upper}]: it cannot move", joint.name));
                        }
                        if effort > MAX_PLAUSIBLE_EFFORT {
                            warnings.push(format!("joint '{}': effort limit {effort:e} N·m is past {MAX_PLAUSIBLE_EFFORT} N·m: its torque is in effect unclamped", joint.name));
                        }
                        let idx = links.len();
                        let jidx = joints.len();
                        links.push(new_link(name, Some(parent.link), Some(jidx)));
                        joints.push((
                            joint_order[joint.name.as_str()],
                            JointSpec {
                                name: joint.name.clone(),
                                parent: parent.link,
                                child: idx,
                                origin: parent.pose * origin,
                                axis: Unit::new_normalize(axis),
                                lower,
                                upper,
                                effort,
                                velocity,
                            },
                        ));
                        (idx, Isometry3::identity())
                    }
                    ref other => bail!("joint '{}': unsupported joint type {other:?}", joint.name),
                }
            }
        };
        frames.push((name.to_string(), Frame { link: link_idx, pose: pose_in_link }));
        let frame_idx = frames.len() - 1;
        let link = &mut links[link_idx];
        if link.name != name {
            link.merged.push(name.to_string());
        }
        let ine = inertial(ul)?;
        link.inertial = combine(&link.inertial, &ine, &pose_in_link);
        for c in &ul.collision {
            let origin = pose(&c.origin).with_context(|| format!("link '{}' collision origin", ul.name))?;
            if let Some((g, local)) = geom(&c.geometry, dir, ul, opts.use_meshes, &mut warnings)? {
                // A mesh proxy box sits in link coordinates already; primitives in the collision frame.
                let at = if matches!(c.geometry, urdf_rs::Geometry::Mesh { .. }) && !matches!(g, Geom::Hull { .. }) {
                    pose_in_link * local
                } else {
                    pose_in_link * origin * local
                };
                link.collisions.push(Shape { pose: at, geom: g });
            }
        }
        for v in &ul.visual {
            let origin = pose(&v.origin).with_context(|| format!("link '{}' visual origin", ul.name))?;
            // Visual meshes are only drawn; a missing one is dropped here (its collision twin warns).
            if let urdf_rs::Geometry::Mesh { .. } = v.geometry {
                continue;
            }
            if let Some((g, local)) = geom(&v.geometry, dir, ul, opts.use_meshes, &mut warnings)? {
                link.visuals.push(Shape { pose: pose_in_link * origin * local, geom: g });
            }
        }
        // Push children in reverse so the stack pops them in file order.
        if let Some(cs) = children.get(name) {
            for j in cs.iter().rev() {
                if opts.drop_subtrees.iter().any(|d| d == &j.child.link) {
                    continue;
                }
                stack.push((j.child.link.as_str(), Some((frame_idx, *j))));
            }
        }
    }

    // Every link must hang off the root (a loop of joints elsewhere leaves its links
    // with parents but unreachable), except the subtrees left out on purpose.
    let mut dropped: HashSet<&str> = opts.drop_subtrees.iter().map(|d| d.as_str()).collect();
    let mut grew = true;
    while grew {
        grew = false;
        for j in &robot.joints {
            if dropped.contains(j.parent.link.as_str()) && dropped.insert(j.child.link.as_str()) {
                grew = true;
            }
        }
    }
    let reached: HashSet<&str> = frames.iter().map(|(n, _)| n.as_str()).collect();
    let stray: Vec<&str> =
        robot.links.iter().map(|l| l.name.as_str()).filter(|n| !reached.contains(n) && !dropped.contains(n)).collect();
    if !stray.is_empty() {
        bail!("links not connected to the root '{root}' (a loop of joints?): {}", stray.join(", "));
    }
    for link in &mut links {
        let (t, floored) = floor_principal(&link.inertial.inertia);
        if floored {
            warnings.push(format!("link '{}': singular inertia, principal moments floored", link.name));
        }
        link.inertial.inertia = t;
        if link.inertial.mass <= 0.0 && link.parent.is_some() {
            bail!("link '{}' is moved by a joint but has no mass", link.name);
        }
    }
    // Joints in URDF order; links were created depth-first, which keeps parents first.
    let mut order: Vec<usize> = (0..joints.len()).collect();
    order.sort_by_key(|&i| joints[i].0);
    let mut remap = vec![0; joints.len()];
    for (new, &old) in order.iter().enumerate() {
        remap[old] = new;
    }
    for link in &mut links {
        link.joint = link.joint.map(|j| remap[j]);
    }
    let joints: Vec<JointSpec> = order.iter().map(|&i| joints[i].1.clone()).collect();
    Ok(RobotModel { name: robot.name.clone(), source: Default::default(), links, joints, frames, warnings })
}

fn new_link(name: &str, parent: Option<usize>, joint: Option<usize>) -> Link {
    Link {
        name: name.to_string(),
        parent,
        joint,
        inertial: Inertial::zero(),
        collisions: Vec::new(),
        visuals: Vec::new(),
        merged: Vec::new(),
    }
}
