//! Everything sent to Rerun. This module: the scene, the robot's links with their
//! shapes, each control step's rows (poses, joints, base, contacts), events.
//! [`layout`]: the default blueprints' parts; [`stream`]: opening, flushing and
//! closing recordings; the rest, what each command logs.

pub mod dataset;
pub mod eval;
pub mod follow;
pub mod lab;
pub mod layout;
pub mod paths;
pub mod rrd_file;
pub mod series;
pub mod session;
pub mod stream;
pub mod training;

use anyhow::Result;
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use rerun::RecordingStream;

pub use layout::{blueprint, events_view, send_layout, view_path, view_with_eye, Eye, Layout, PlotLook, ViewEye, VELOCITY_Y_RANGE};
pub use stream::{
    check_logging_on, close_file, close_file_as, flush, flush_or_give_up, flush_regularly, interrupted_path, is_rrd, lower_this_threads_priority, open,
    open_with, partial_path, unused_recording_path, write_error, FileLog, Sink, WriteWatch, DISK_FULL_BELOW, FLUSH_STALL_TIMEOUT,
};
#[cfg(all(test, target_os = "linux"))]
pub(crate) use stream::nice_of_threads;

use crate::control::BalanceInfo;
use crate::robot::{Geom, Robot};
use crate::sim::{Contacts, Scene, SimState};

pub const APP_ID: &str = "dldl-lab";

fn f3(v: &Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

fn quat(q: &UnitQuaternion<f64>) -> rerun::Quaternion {
    let q = q.quaternion();
    rerun::Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32])
}

const KIND_COLOURS: [(&str, [u8; 3]); 5] = [
    ("door_frame", [120, 120, 130]),
    ("shutter", [200, 150, 60]),
    ("conveyor", [70, 90, 160]),
    ("cargo", [170, 120, 70]),
    ("obstacle", [190, 60, 50]),
];

/// Logs a floor tile around `centre` (static), `half` metres each way.
pub fn log_floor(rec: &RecordingStream, centre: [f64; 2], half: [f64; 2]) -> Result<()> {
    rec.log_static(
        paths::FLOOR,
        &rerun::Boxes3D::from_centers_and_half_sizes(
            [[centre[0] as f32, centre[1] as f32, -0.005]],
            [[half[0] as f32, half[1] as f32, 0.005]],
        )
        .with_colors([[60u8, 60, 60]])
        .with_fill_mode(rerun::FillMode::Solid),
    )?;
    Ok(())
}

/// Logs the scene's boxes and a floor under them (static).
pub fn log_scene(rec: &RecordingStream, scene: &Scene) -> Result<()> {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in scene.objects.iter().map(|o| o.pose.translation.vector).chain(scene.tasks.iter().map(|t| t.start.translation.vector)) {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    if lo[0].is_finite() {
        let margin = scene.scale * 1.5;
        log_floor(rec, [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0], [(hi[0] - lo[0]) / 2.0 + margin, (hi[1] - lo[1]) / 2.0 + margin])?;
    }
    for o in &scene.objects {
        let colour = KIND_COLOURS.iter().find(|(k, _)| *k == o.kind).map(|(_, c)| *c).unwrap_or([150, 150, 150]);
        rec.log_static(
            paths::scene_object(&o.name),
            &rerun::Boxes3D::from_centers_and_half_sizes([f3(&o.pose.translation.vector)], [f3(&o.half)])
                .with_quaternions([quat(&o.pose.rotation)])
                .with_colors([colour])
                .with_fill_mode(rerun::FillMode::Solid),
        )?;
    }
    Ok(())
}

/// Logs each link's collision shapes (static, in the link frame), under entity name `name`
/// (the robot's own, or another for a second robot in the same recording).
pub fn log_robot_shapes(rec: &RecordingStream, robot: &Robot, name: &str) -> Result<()> {
    for (i, link) in robot.model.links.iter().enumerate() {
        // Drawn in the link's frame, which each step's `link_poses` row places.
        let frame = rerun::CoordinateFrame::new(paths::link_frame(name, &link.name));
        let log = |kind: &str, shapes: &dyn rerun::AsComponents| rec.log_static(paths::link_shapes(name, &link.name, kind), &[shapes, &frame as &dyn rerun::AsComponents]);
        let colour: [u8; 3] = if robot.feet.contains(&i) { [40, 40, 40] } else { [200, 200, 210] };
        let (mut boxes, mut cyls, mut caps, mut balls) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for s in &link.collisions {
            match &s.geom {
                Geom::Box { half } => boxes.push((s.pose, *half)),
                Geom::Cylinder { half_length, radius } => cyls.push((s.pose, *half_length, *radius)),
                Geom::Capsule { half_length, radius } => caps.push((s.pose, *half_length, *radius)),
                Geom::Sphere { radius } => balls.push((s.pose, *radius)),
                Geom::Hull { points, .. } => {
                    // Drawn as its bounding box.
                    let (lo, hi) = points.iter().fold(
                        (Vector3::repeat(f64::INFINITY), Vector3::repeat(f64::NEG_INFINITY)),
                        |(lo, hi), p| (lo.inf(&p.coords), hi.sup(&p.coords)),
                    );
                    let c = s.pose * nalgebra::Point3::from((lo + hi) / 2.0);
                    boxes.push((Isometry3::from_parts(c.coords.into(), s.pose.rotation), (hi - lo) / 2.0));
                }
            }
        }
        if !boxes.is_empty() {
            log(
                "boxes",
                &rerun::Boxes3D::from_centers_and_half_sizes(
                    boxes.iter().map(|(p, _)| f3(&p.translation.vector)),
                    boxes.iter().map(|(_, h)| f3(h)),
                )
                .with_quaternions(boxes.iter().map(|(p, _)| quat(&p.rotation)))
                .with_colors([colour])
                .with_fill_mode(rerun::FillMode::Solid),
            )?;
        }
        if !cyls.is_empty() {
            log(
                "cylinders",
                &rerun::Cylinders3D::from_lengths_and_radii(
                    cyls.iter().map(|(_, h, _)| (2.0 * h) as f32),
                    cyls.iter().map(|(_, _, r)| *r as f32),
                )
                .with_centers(cyls.iter().map(|(p, _, _)| f3(&p.translation.vector)))
                .with_quaternions(cyls.iter().map(|(p, _, _)| quat(&p.rotation)))
                .with_colors([colour]),
            )?;
        }
        if !caps.is_empty() {
            // Rerun capsules start at their origin and run along +z.
            log(
                "capsules",
                &rerun::Capsules3D::from_lengths_and_radii(
                    caps.iter().map(|(_, h, _)| (2.0 * h) as f32),
                    caps.iter().map(|(_, _, r)| *r as f32),
                )
                .with_translations(caps.iter().map(|(p, h, _)| f3(&(p.translation.vector - p.rotation * Vector3::z() * *h))))
                .with_quaternions(caps.iter().map(|(p, _, _)| quat(&p.rotation)))
                .with_colors([colour]),
            )?;
        }
        if !balls.is_empty() {
            log(
                "spheres",
                &rerun::Ellipsoids3D::from_centers_and_radii(
                    balls.iter().map(|(p, _)| f3(&p.translation.vector)),
                    balls.iter().map(|(_, r)| *r as f32),
                )
                .with_colors([colour]),
            )?;
        }
    }
    rec.log_static(paths::joint_positions(name), &rerun::SeriesLines::new().with_names(robot.model.joints.iter().map(|j| format!("{name} {}", j.name))))?;
    for kind in ["linvel", "angvel"] {
        rec.log_static(paths::base_velocity(name, kind), &rerun::SeriesLines::new().with_names(["x", "y", "z"].map(|a| format!("{name} {kind} {a}"))))?;
    }
    Ok(())
}

/// Logs one control step of a robot (its entities `p`) into `series`, a row at the
/// step's time: link poses, joints, base velocity, contacts, CoM.
pub fn log_step(
    rec: &RecordingStream,
    series: &mut series::SeriesBuffer,
    p: &paths::RobotPaths,
    step: u64,
    state: &SimState,
    contacts: &Contacts,
    balance: Option<&BalanceInfo>,
) -> Result<()> {
    set_step_time(rec, step, state.time);
    series.begin_row(rec)?;
    for (frame, pose) in p.link_frames.iter().zip(&state.link_poses) {
        series.frame_transform(&p.link_poses, frame, f3(&pose.translation.vector), quat(&pose.rotation));
    }
    series.scalars(&p.joints, state.q.iter().copied());
    series.scalars(&p.linvel, [0, 1, 2].map(|k| state.base_linvel[k]));
    series.scalars(&p.angvel, [0, 1, 2].map(|k| state.base_angvel[k]));
    series.scalars(&p.height, [state.base.translation.z]);
    series.points(&p.contact_points, contacts.points.iter().map(|c| f3(&c.position)));
    // Arrow length: 1 m per 500 N.
    series.arrows(&p.contact_forces, contacts.points.iter().map(|c| (f3(&(c.force / 500.0)), f3(&c.position))));
    if let Some(b) = balance {
        series.points(&p.com, [f3(&b.com)]);
    }
    Ok(())
}

/// The time a control step's data is logged at, on this thread: its step and simulated time.
/// Not on a disabled stream (`bench lab`'s logging-off loop), which warns of it.
pub fn set_step_time(rec: &RecordingStream, step: u64, time: f64) {
    if rec.is_enabled() {
        rec.set_time_sequence(paths::STEP, step as i64);
        rec.set_duration_secs(paths::SIM_TIME, time);
    }
}

/// The lab's own step for what is logged next on this thread (not on a disabled stream,
/// as [`set_step_time`]).
pub fn set_lab_step(rec: &RecordingStream, lab_step: u64) {
    if rec.is_enabled() {
        rec.set_time_sequence(paths::LAB_STEP, lab_step as i64);
    }
}

/// Writes a one-line event into the recording's log at `level`
/// (`rerun::TextLogLevel::{ERROR, WARN, INFO}`: the Events view colours it).
pub fn log_event(rec: &RecordingStream, level: &str, text: &str) -> Result<()> {
    rec.log(paths::events(), &rerun::TextLog::new(text).with_level(level))?;
    Ok(())
}
