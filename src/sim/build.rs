//! RobotModel + Scene -> rapier sets, and the per-step plumbing on them.
//! Rapier speaks f32 glam; everything outside this file speaks f64 nalgebra.

use std::collections::HashMap;

use anyhow::{bail, Context, Result};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rapier3d::prelude::*;

use super::actuation::{pd_drive, JointDrive};
use super::contact::{ContactPoint, Contacts, Other};
use super::scene::Scene;
use super::{SimParams, SimState, GRAVITY};
use crate::robot::{Geom, Robot};

/// Collision-group bit of the floor and scene.
const WORLD_GROUP: u32 = 1;
/// Bit of robot links in no configured group.
const UNGROUPED: u32 = 1 << 1;
/// First bit of the configured robot groups.
const FIRST_ROBOT_GROUP: u32 = 2;
/// Friction of robot links other than the soles.
const BODY_FRICTION: f32 = 0.6;
/// A joint's limit constraint is engaged only within this of a range end (rad),
/// plus the distance it can travel in two steps. Each engaged limit is one more
/// constraint (one more mass-matrix solve) per substep; far from the ends it can't act.
const LIMIT_MARGIN: f64 = 0.05;

/// How near (m) two shapes count as touching. A resting contact's points are at a gap
/// of zero or less (rapier lets them sink up to its 5 mm allowed error); a predictive
/// one's, which the solver also lists, are up to its 2 cm prediction distance apart.
/// The gap is the narrow phase's, which rapier recycles until a pair has moved 5 cm:
/// a graze with no impulse can be missed, a touch that pushes cannot.
pub const TOUCH_DISTANCE: f64 = 1e-3;

#[derive(Clone, Copy, Debug)]
enum Owner {
    Link(usize),
    Floor,
    Object(usize),
}

pub(super) struct World {
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    pipeline: PhysicsPipeline,
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    ccd: CCDSolver,
    soft: SoftBodySet,
    integration: IntegrationParameters,
    gravity: Vector,
    link_bodies: Vec<RigidBodyHandle>,
    multibody: MultibodyIndex,
    /// Multibody link id of each model link.
    mb_links: Vec<usize>,
    /// Generalised-velocity index of each joint.
    dofs: Vec<usize>,
    owners: HashMap<ColliderHandle, Owner>,
    /// Saturated torque per joint this step (0 when implicit).
    saturated: Vec<f64>,
}

pub(super) fn pose_of(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion();
    Pose::from_parts(
        Vector::new(t.x as f32, t.y as f32, t.z as f32),
        Rotation::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32).normalize(),
    )
}

pub(super) fn iso_of(p: &Pose) -> Isometry3<f64> {
    let t = p.translation;
    let q = p.rotation;
    Isometry3::from_parts(
        Translation3::new(t.x as f64, t.y as f64, t.z as f64),
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w as f64, q.x as f64, q.y as f64, q.z as f64)),
    )
}

fn vec_of(v: &Vector3<f64>) -> Vector {
    Vector::new(v.x as f32, v.y as f32, v.z as f32)
}

fn vec3_of(v: Vector) -> Vector3<f64> {
    Vector3::new(v.x as f64, v.y as f64, v.z as f64)
}

fn collider_for(geom: &Geom, pose: &Isometry3<f64>, link: &str) -> Result<ColliderBuilder> {
    let f = |v: f64| v as f32;
    let (builder, local) = match geom {
        Geom::Box { half } => (ColliderBuilder::cuboid(f(half.x), f(half.y), f(half.z)), *pose),
        Geom::Capsule { half_length, radius } => (ColliderBuilder::capsule_z(f(*half_length), f(*radius)), *pose),
        // rapier's cylinder runs along y; ours along z.
        Geom::Cylinder { half_length, radius } => (
            ColliderBuilder::cylinder(f(*half_length), f(*radius)),
            pose * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2),
        ),
        Geom::Sphere { radius } => (ColliderBuilder::ball(f(*radius)), *pose),
        Geom::Hull { points, source } => {
            let pts: Vec<Vector> = points.iter().map(|p| vec_of(&p.coords)).collect();
            let b = ColliderBuilder::convex_hull(&pts)
                .with_context(|| format!("link '{link}': no convex hull for mesh {}", source.display()))?;
            (b, *pose)
        }
    };
    Ok(builder.position(pose_of(&local)))
}

impl World {
    pub(super) fn new(robot: &Robot, scene: Option<&Scene>, params: &SimParams) -> Result<Self> {
        let model = &robot.model;
        let cfg = &robot.config;
        let mut bodies = RigidBodySet::new();
        let mut colliders = ColliderSet::new();
        let mut multibody_joints = MultibodyJointSet::new();
        let mut owners = HashMap::new();

        // Collision groups: one bit per configured group, filters from `self_collide`.
        let groups: Vec<Option<usize>> = model.links.iter().map(|l| cfg.collision_group(&l.name)).collect();
        if cfg.collision_groups.len() > 30 {
            bail!("at most 30 collision groups");
        }
        let bit = |g: Option<usize>| g.map(|g| 1u32 << (FIRST_ROBOT_GROUP as usize + g)).unwrap_or(UNGROUPED);
        let filter_of = |g: Option<usize>| {
            let mut filter = WORLD_GROUP;
            if let Some(g) = g {
                let name = &cfg.collision_groups[g].name;
                for [a, b] in &cfg.self_collide {
                    let other = if a == name { Some(b) } else if b == name { Some(a) } else { None };
                    if let Some(o) = other {
                        filter |= bit(cfg.collision_groups.iter().position(|c| &c.name == o));
                    }
                }
            }
            filter
        };

        let mut link_bodies = Vec::with_capacity(model.links.len());
        for (i, link) in model.links.iter().enumerate() {
            let ine = &link.inertial;
            let t = &ine.inertia;
            let inertia = Matrix::from_cols_array(&[
                t[(0, 0)] as f32,
                t[(1, 0)] as f32,
                t[(2, 0)] as f32,
                t[(0, 1)] as f32,
                t[(1, 1)] as f32,
                t[(2, 1)] as f32,
                t[(0, 2)] as f32,
                t[(1, 2)] as f32,
                t[(2, 2)] as f32,
            ]);
            let mp = MassProperties::with_inertia_matrix(vec_of(&ine.com), ine.mass as f32, inertia);
            let body = RigidBodyBuilder::dynamic().can_sleep(false).additional_mass_properties(mp).build();
            let h = bodies.insert(body);
            link_bodies.push(h);
            let is_foot = robot.feet.contains(&i);
            let groups_i =
                InteractionGroups::new(Group::from_bits_truncate(bit(groups[i])), Group::from_bits_truncate(filter_of(groups[i])), InteractionTestMode::And);
            for s in &link.collisions {
                let friction = if is_foot { cfg.sole.friction as f32 } else { BODY_FRICTION };
                let c = collider_for(&s.geom, &s.pose, &link.name)?.density(0.0).friction(friction).collision_groups(groups_i);
                let ch = colliders.insert_with_parent(c, h, &mut bodies);
                owners.insert(ch, Owner::Link(i));
            }
        }
        for (ji, j) in model.joints.iter().enumerate() {
            let axis = vec_of(&j.axis.into_inner()).normalize();
            let basis = Pose::from_rotation(Rotation::from_rotation_arc(Vector::X, axis));
            let joint = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                .local_frame1(pose_of(&j.origin) * basis)
                .local_frame2(basis)
                .contacts_enabled(false)
                .limits(JointAxis::AngX, [j.lower as f32, j.upper as f32])
                .build();
            // Engaged per step by `actuate` when the joint nears a range end.
            let mut joint = joint;
            joint.limit_axes.remove(JointAxesMask::ANG_X);
            multibody_joints
                .insert(link_bodies[j.parent], link_bodies[j.child], joint, true)
                .with_context(|| format!("rapier refused joint '{}' (#{ji})", j.name))?;
        }
        let root_link = multibody_joints.rigid_body_link(link_bodies[0]).context("robot has no joints")?;
        let multibody = root_link.multibody;
        let mut mb_links = Vec::with_capacity(model.links.len());
        for h in &link_bodies {
            mb_links.push(multibody_joints.rigid_body_link(*h).context("link not in the multibody")?.id);
        }
        let mb = multibody_joints.get_multibody_mut(multibody).context("multibody")?;
        let dofs: Vec<usize> = model.joints.iter().map(|j| mb.link(mb_links[j.child]).unwrap().assembly_id()).collect();
        // No damping on the floating base; joint damping is the PD's kd, set per step.
        mb.damping_mut().fill(0.0);

        // Floor and scene: one fixed body.
        let ground = bodies.insert(RigidBodyBuilder::fixed().build());
        let world_groups = InteractionGroups::new(Group::from_bits_truncate(WORLD_GROUP), Group::ALL, InteractionTestMode::And);
        let floor_friction = scene.map(|s| s.floor_friction).unwrap_or(1.0) as f32;
        let floor = ColliderBuilder::new(SharedShape::halfspace(Vector::Z)).friction(floor_friction).collision_groups(world_groups);
        owners.insert(colliders.insert_with_parent(floor, ground, &mut bodies), Owner::Floor);
        if let Some(scene) = scene {
            for (k, o) in scene.objects.iter().enumerate() {
                let c = ColliderBuilder::cuboid(o.half.x as f32, o.half.y as f32, o.half.z as f32)
                    .position(pose_of(&o.pose))
                    .friction(0.6)
                    .collision_groups(world_groups);
                owners.insert(colliders.insert_with_parent(c, ground, &mut bodies), Owner::Object(k));
            }
        }

        let integration = IntegrationParameters {
            dt: params.dt as f32,
            num_solver_iterations: params.solver_iterations(robot),
            ..IntegrationParameters::default()
        };
        let n = model.joints.len();
        Ok(Self {
            bodies,
            colliders,
            impulse_joints: ImpulseJointSet::new(),
            multibody_joints,
            pipeline: PhysicsPipeline::new(),
            islands: IslandManager::new(),
            broad_phase: BroadPhaseBvh::new(),
            narrow_phase: NarrowPhase::new(),
            ccd: CCDSolver::new(),
            soft: SoftBodySet::new(),
            integration,
            gravity: Vector::new(0.0, 0.0, -GRAVITY as f32),
            link_bodies,
            multibody,
            mb_links,
            dofs,
            owners,
            saturated: vec![0.0; n],
        })
    }

    fn mb(&self) -> &Multibody {
        self.multibody_joints.get_multibody(self.multibody).expect("robot multibody exists for the world's lifetime")
    }

    fn mb_mut(&mut self) -> &mut Multibody {
        self.multibody_joints.get_multibody_mut(self.multibody).expect("robot multibody exists for the world's lifetime")
    }

    /// Base pose, joint positions, everything at rest.
    pub(super) fn set_state(&mut self, robot: &Robot, base: &Isometry3<f64>, q: &[f64]) {
        let root = self.link_bodies[0];
        self.bodies[root].set_position(pose_of(base), true);
        let joints = &robot.model.joints;
        let mb_links = self.mb_links.clone();
        let dofs = self.dofs.clone();
        let mb = self.mb_mut();
        let mut disp = vec![0.0f32; mb.ndofs()];
        for (j, spec) in joints.iter().enumerate() {
            let cur = mb.link(mb_links[spec.child]).unwrap().joint().coords()[3];
            disp[dofs[j]] = q[j] as f32 - cur;
        }
        mb.apply_displacements(&disp);
        mb.generalized_velocity_mut().fill(0.0);
        let mb = self.multibody_joints.get_multibody_mut(self.multibody).unwrap();
        mb.forward_kinematics(&self.bodies, true);
        mb.update_rigid_bodies(&mut self.bodies, true);
        for h in &self.link_bodies {
            let b = &mut self.bodies[*h];
            b.reset_forces(false);
            b.reset_torques(false);
            // The state reads the bodies' velocities, which the multibody's update leaves
            // as they were: a reset after steps would report the old motion until the next.
            b.set_linvel(Default::default(), false);
            b.set_angvel(Default::default(), false);
        }
    }

    /// Sets the external force on the base (N, world frame) for the next step.
    pub(super) fn set_base_force(&mut self, force: &Vector3<f64>) {
        let root = &mut self.bodies[self.link_bodies[0]];
        root.reset_forces(true);
        if force.norm_squared() > 0.0 {
            root.add_force(vec_of(force), true);
        }
    }

    pub(super) fn actuate(&mut self, robot: &Robot, targets: &[f64]) {
        let table = &robot.table;
        let joints = &robot.model.joints;
        let mb_links = &self.mb_links;
        let dofs = &self.dofs;
        let saturated = &mut self.saturated;
        let mb = self.multibody_joints.get_multibody_mut(self.multibody).unwrap();
        let dt = self.integration.dt as f64;
        for (j, spec) in joints.iter().enumerate() {
            let id = mb_links[spec.child];
            let q = mb.link(id).unwrap().joint().coords()[3] as f64;
            let qd = mb.generalized_velocity()[dofs[j]] as f64;
            let reach = LIMIT_MARGIN + 2.0 * qd.abs() * dt;
            let near = q - spec.lower < reach || spec.upper - q < reach;
            let data = &mut mb.link_mut(id).unwrap().joint.data;
            if near {
                data.limit_axes.insert(JointAxesMask::ANG_X);
            } else {
                data.limit_axes.remove(JointAxesMask::ANG_X);
            }
            match pd_drive(table.kp[j], table.kd[j], spec.effort, targets[j], q, qd) {
                JointDrive::Implicit { kp, target, kd } => {
                    mb.link_mut(id).unwrap().joint.set_spring(3, kp as f32, target as f32);
                    mb.damping_mut()[dofs[j]] = kd as f32;
                    saturated[j] = 0.0;
                }
                JointDrive::Saturated { torque } => {
                    mb.link_mut(id).unwrap().joint.set_spring(3, 0.0, 0.0);
                    mb.damping_mut()[dofs[j]] = 0.0;
                    saturated[j] = torque;
                }
            }
        }
        for h in &self.link_bodies {
            self.bodies[*h].reset_torques(false);
        }
        for (j, spec) in joints.iter().enumerate() {
            let tau = self.saturated[j];
            if tau != 0.0 {
                let child = self.link_bodies[spec.child];
                let axis = *self.bodies[child].rotation() * vec_of(&spec.axis.into_inner());
                let t = axis * tau as f32;
                self.bodies[child].add_torque(t, true);
                self.bodies[self.link_bodies[spec.parent]].add_torque(-t, true);
            }
        }
    }

    pub(super) fn step(&mut self) {
        self.pipeline.step(
            self.gravity,
            &self.integration,
            &mut self.islands,
            &mut self.broad_phase,
            &mut self.narrow_phase,
            &mut self.bodies,
            &mut self.colliders,
            &mut self.impulse_joints,
            &mut self.multibody_joints,
            &mut self.soft,
            &mut self.ccd,
            &(),
            &(),
        );
    }

    /// Adds this physics step's contacts (pairs within [`TOUCH_DISTANCE`]) to `out`.
    pub(super) fn classify_contacts(&self, out: &mut Contacts, robot: &Robot, dt: f64) {
        out.points.clear();
        for pair in self.narrow_phase.contact_pairs() {
            if !pair.has_any_active_contact() {
                continue;
            }
            let (Some(&o1), Some(&o2)) = (self.owners.get(&pair.collider1), self.owners.get(&pair.collider2)) else {
                continue;
            };
            // Put a robot link first; `flip` means the link is collider 2.
            let (link, other, flip) = match (o1, o2) {
                (Owner::Link(a), Owner::Link(b)) => (a, Other::Link(b), false),
                (Owner::Link(a), Owner::Floor) => (a, Other::Floor, false),
                (Owner::Link(a), Owner::Object(k)) => (a, Other::Object(k), false),
                (Owner::Floor, Owner::Link(b)) => (b, Other::Floor, true),
                (Owner::Object(k), Owner::Link(b)) => (b, Other::Object(k), true),
                _ => continue,
            };
            // Rapier's solver contacts include predictive ones, up to its prediction
            // distance (2 cm) apart: a link that near had counted as touching a beam 2 cm
            // above the head. A pair touches once a point is within TOUCH_DISTANCE or
            // carries an impulse.
            let touching = pair.manifolds().iter().any(|m| m.points.iter().any(|p| f64::from(p.dist) <= TOUCH_DISTANCE || p.data.impulse > 0.0));
            if !touching {
                continue;
            }
            let is_foot = |l: usize| robot.feet.contains(&l);
            match other {
                Other::Floor => {
                    out.on_floor[link] = true;
                    if !is_foot(link) {
                        out.add_non_foot(link, other);
                    }
                }
                Other::Object(k) => {
                    if is_foot(link) {
                        if !out.feet_on_objects.contains(&(link, k)) {
                            out.feet_on_objects.push((link, k));
                        }
                    } else {
                        out.add_non_foot(link, other);
                    }
                }
                Other::Link(b) => {
                    if !is_foot(link) {
                        out.add_non_foot(link, other);
                    }
                    if !is_foot(b) {
                        out.add_non_foot(b, Other::Link(link));
                    }
                }
            }
            let pos1 = self.colliders[pair.collider1].position();
            for m in pair.manifolds() {
                let n = vec3_of(m.data.normal);
                for pt in &m.points {
                    if pt.data.impulse <= 0.0 {
                        continue;
                    }
                    let p = vec3_of(pos1.transform_point(pt.local_p1));
                    // Impulse acts on collider 2 along +n, on collider 1 along -n.
                    let f = n * (pt.data.impulse as f64 / dt);
                    out.points.push(ContactPoint { link, other, position: p, force: if flip { f } else { -f } });
                }
            }
        }
    }

    pub(super) fn state(&self, robot: &Robot, time: f64) -> SimState {
        let mb = self.mb();
        let joints = &robot.model.joints;
        let q = joints.iter().map(|s| mb.link(self.mb_links[s.child]).unwrap().joint().coords()[3] as f64).collect();
        let qd = self.dofs.iter().map(|&d| mb.generalized_velocity()[d] as f64).collect();
        let link_poses: Vec<Isometry3<f64>> = self.link_bodies.iter().map(|h| iso_of(self.bodies[*h].position())).collect();
        let link_com_vel = self.link_bodies.iter().map(|h| vec3_of(self.bodies[*h].linvel())).collect();
        let root = &self.bodies[self.link_bodies[0]];
        let base = link_poses[0];
        let origin = Point3::from(base.translation.vector);
        let base_linvel = vec3_of(root.velocity_at_point(vec_of(&origin.coords)));
        let base_angvel = vec3_of(root.angvel());
        SimState { time, base, base_linvel, base_angvel, q, qd, link_poses, link_com_vel }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rapier3d::na;
    use rapier3d::utils::AngularInertiaOps;

    /// vendor/rapier3d assembles the mass matrix on each link's own and ancestors' DoF
    /// columns only. This holds it to the two facts that rest on: the Jacobian is zero
    /// elsewhere, and the matrix rapier factorises is the dense sum of Jᵀ M J it replaced.
    #[test]
    fn the_patched_mass_matrix_is_the_dense_sum_over_links() {
        for name in ["g1", "h1_2"] {
            let robot = Robot::by_name(name).unwrap();
            let mut world = World::new(&robot, None, &SimParams::default()).unwrap();
            // Joints away from zero, so the Jacobians have no accidental zeros.
            let q: Vec<f64> = robot.table.q_default.iter().enumerate().map(|(j, q)| q + 0.1 * ((j % 5) as f64 - 2.0)).collect();
            let base = Isometry3::from_parts(Translation3::new(0.1, -0.2, 1.0), UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3));
            world.set_state(&robot, &base, &q);
            // Stepping gives the bodies their world-frame mass properties.
            for _ in 0..3 {
                world.actuate(&robot, &q);
                world.step();
            }
            let bodies = &world.bodies;
            let mb = world.multibody_joints.get_multibody_mut(world.multibody).unwrap();
            mb.dof_inverse_inertia(bodies); // reassembles M + armature at this pose
            let n = mb.ndofs();
            let mut dense = na::DMatrix::<f32>::zeros(n, n);
            let mut skipped = 0;
            for (i, link) in mb.links().enumerate() {
                let mut moves_with = vec![false; n];
                let mut up = Some(i);
                while let Some(k) = up {
                    let l = mb.link(k).unwrap();
                    moves_with[l.assembly_id()..l.assembly_id() + l.joint().ndofs()].fill(true);
                    up = l.parent_id();
                }
                let jac = mb.body_jacobian(i);
                for c in (0..n).filter(|&c| !moves_with[c]) {
                    assert!(jac.column(c).iter().all(|&v| v == 0.0), "{name}: link {i} Jacobian column {c}");
                    skipped += 1;
                }
                let props = bodies[link.rigid_body_handle()].mass_properties();
                let mass = props.effective_mass();
                let inertia: na::Matrix3<f32> = props.effective_angular_inertia().into_matrix().into();
                let mut m6 = na::Matrix6::<f32>::zeros();
                m6[(0, 0)] = mass.x;
                m6[(1, 1)] = mass.y;
                m6[(2, 2)] = mass.z;
                m6.fixed_view_mut::<3, 3>(3, 3).copy_from(&inertia);
                dense += jac.transpose() * m6 * jac;
            }
            assert!(skipped > n * mb.num_links() / 2, "{name}: most columns are skipped ({skipped})");
            // The base's translation DoFs carry the whole robot.
            let total = robot.model.total_mass() as f32;
            for d in 0..3 {
                assert!((dense[(d, d)] - total).abs() < 1e-4 * total, "{name}: M[{d},{d}] = {} of {total} kg", dense[(d, d)]);
            }
            for d in 0..n {
                dense[(d, d)] += mb.armature()[d];
            }
            let (p, l, u) = mb.inv_augmented_mass().clone().unpack();
            let mut factored = l * u;
            p.inv_permute_rows(&mut factored);
            let err = (&factored - &dense).amax();
            assert!(err <= 1e-5 * dense.amax(), "{name}: |M - dense| = {err} of {}", dense.amax());
        }
    }
}
