//! `dldl robot convert`: our URDF from an official one. Joints, limits, masses and
//! inertias are carried over (fixed links merged); mesh proxies become primitives
//! (cylinder along a dominant axis, else box) and each foot gets a flat box sole.
//! Cylinders rather than capsules so that MuJoCo's URDF importer reads the same file.

use std::fmt::Write as _;

use anyhow::{bail, Result};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use super::config::{RobotConfig, ShapeOverride};
use super::model::{Geom, RobotModel, Shape};

/// Replaces every link's shapes by primitives, adds soles, applies overrides.
pub fn to_primitives(model: &mut RobotModel, cfg: &RobotConfig) -> Result<()> {
    let overrides: &[ShapeOverride] = cfg.convert.as_ref().map(|c| c.shapes.as_slice()).unwrap_or(&[]);
    for o in overrides {
        if model.link_index(&o.link).is_none() {
            bail!("shape override names unknown link '{}'", o.link);
        }
    }
    for link in &mut model.links {
        let own: Vec<&ShapeOverride> = overrides.iter().filter(|o| o.link == link.name).collect();
        let shapes: Vec<Shape> = if cfg.foot_links.contains(&link.name) {
            vec![sole(cfg)]
        } else if !own.is_empty() {
            own.iter().filter(|o| o.kind != "none").map(|o| override_shape(o)).collect::<Result<_>>()?
        } else {
            link.collisions.iter().filter_map(fit_primitive).collect()
        };
        link.visuals = shapes.clone();
        link.collisions = shapes;
    }
    Ok(())
}

fn sole(cfg: &RobotConfig) -> Shape {
    let s = &cfg.sole;
    let centre = Vector3::new((s.x[0] + s.x[1]) / 2.0, 0.0, s.bottom + s.thickness / 2.0);
    Shape {
        pose: Isometry3::from_parts(Translation3::from(centre), UnitQuaternion::identity()),
        geom: Geom::Box { half: Vector3::new((s.x[1] - s.x[0]) / 2.0, s.half_width, s.thickness / 2.0) },
    }
}

fn override_shape(o: &ShapeOverride) -> Result<Shape> {
    let pose = Isometry3::from_parts(
        Translation3::new(o.xyz[0], o.xyz[1], o.xyz[2]),
        UnitQuaternion::from_euler_angles(o.rpy[0], o.rpy[1], o.rpy[2]),
    );
    let ok = |n: usize| o.size.len() == n && o.size.iter().all(|v| (super::urdf::MIN_LINK_SIZE..=super::urdf::MAX_LINK_SIZE).contains(v));
    let geom = match o.kind.as_str() {
        "box" if ok(3) => Geom::Box { half: Vector3::new(o.size[0], o.size[1], o.size[2]) / 2.0 },
        "cylinder" if ok(2) => Geom::Cylinder { radius: o.size[0], half_length: o.size[1] / 2.0 },
        "capsule" if ok(2) => Geom::Capsule { radius: o.size[0], half_length: o.size[1] / 2.0 },
        "sphere" if ok(1) => Geom::Sphere { radius: o.size[0] },
        _ => bail!("shape override for '{}': kind '{}' with size {:?} is not valid", o.link, o.kind, o.size),
    };
    Ok(Shape { pose, geom })
}

/// Axis-aligned fit (in the shape's frame): a cylinder when one extent dominates, else a box.
fn fit_primitive(shape: &Shape) -> Option<Shape> {
    let pts: Vec<Point3<f64>> = match &shape.geom {
        Geom::Hull { points, .. } => points.clone(),
        other => other.sample_points(),
    };
    let (mut lo, mut hi) = (Vector3::repeat(f64::INFINITY), Vector3::repeat(f64::NEG_INFINITY));
    for p in &pts {
        lo = lo.inf(&p.coords);
        hi = hi.sup(&p.coords);
    }
    let ext = hi - lo;
    if !ext.iter().all(|e| e.is_finite()) {
        return None;
    }
    let centre = shape.pose * Point3::from((lo + hi) / 2.0);
    let mut axes = [0usize, 1, 2];
    axes.sort_by(|&a, &b| ext[b].total_cmp(&ext[a]));
    let (long, mid, short) = (ext[axes[0]], ext[axes[1]], ext[axes[2]]);
    if long > 1.6 * mid {
        // Align z with the long axis.
        let mut dir = Vector3::zeros();
        dir[axes[0]] = 1.0;
        let rot = UnitQuaternion::rotation_between(&Vector3::z(), &dir).unwrap_or_else(UnitQuaternion::identity);
        Some(Shape {
            pose: Isometry3::from_parts(Translation3::from(centre.coords), shape.pose.rotation * rot),
            geom: Geom::Cylinder { radius: (mid + short) / 4.0, half_length: long / 2.0 },
        })
    } else {
        Some(Shape {
            pose: Isometry3::from_parts(Translation3::from(centre.coords), shape.pose.rotation),
            geom: Geom::Box { half: ext / 2.0 },
        })
    }
}

/// Writes a model as URDF (merged links, primitive shapes, full limits).
pub fn write_urdf(model: &RobotModel, header: &str) -> Result<String> {
    let mut s = String::new();
    let origin = |p: &Isometry3<f64>| {
        let t = p.translation.vector;
        let (r, pi, y) = p.rotation.euler_angles();
        format!("<origin xyz=\"{} {} {}\" rpy=\"{} {} {}\"/>", t.x, t.y, t.z, r, pi, y)
    };
    writeln!(s, "<?xml version=\"1.0\"?>")?;
    for line in header.lines() {
        // "--" may not appear inside an XML comment.
        writeln!(s, "<!-- {} -->", line.replace("--", "- -"))?;
    }
    writeln!(s, "<robot name=\"{}\">", model.name)?;
    for link in &model.links {
        writeln!(s, "  <link name=\"{}\">", link.name)?;
        if !link.merged.is_empty() {
            writeln!(s, "    <!-- merged fixed links: {} -->", link.merged.join(", "))?;
        }
        let i = &link.inertial;
        writeln!(s, "    <inertial>")?;
        writeln!(s, "      <origin xyz=\"{} {} {}\" rpy=\"0 0 0\"/>", i.com.x, i.com.y, i.com.z)?;
        writeln!(s, "      <mass value=\"{}\"/>", i.mass)?;
        let t = &i.inertia;
        writeln!(
            s,
            "      <inertia ixx=\"{}\" ixy=\"{}\" ixz=\"{}\" iyy=\"{}\" iyz=\"{}\" izz=\"{}\"/>",
            t[(0, 0)],
            t[(0, 1)],
            t[(0, 2)],
            t[(1, 1)],
            t[(1, 2)],
            t[(2, 2)]
        )?;
        writeln!(s, "    </inertial>")?;
        for (tag, shapes) in [("visual", &link.visuals), ("collision", &link.collisions)] {
            for sh in shapes {
                let g = match &sh.geom {
                    Geom::Box { half } => format!("<box size=\"{} {} {}\"/>", 2.0 * half.x, 2.0 * half.y, 2.0 * half.z),
                    Geom::Cylinder { half_length, radius } => {
                        format!("<cylinder radius=\"{radius}\" length=\"{}\"/>", 2.0 * half_length)
                    }
                    Geom::Capsule { half_length, radius } => {
                        format!("<capsule radius=\"{radius}\" length=\"{}\"/>", 2.0 * half_length)
                    }
                    Geom::Sphere { radius } => format!("<sphere radius=\"{radius}\"/>"),
                    Geom::Hull { source, .. } => {
                        bail!("link '{}' still has a mesh proxy ({}); convert shapes first", link.name, source.display())
                    }
                };
                writeln!(s, "    <{tag}>\n      {}\n      <geometry>{g}</geometry>\n    </{tag}>", origin(&sh.pose))?;
            }
        }
        writeln!(s, "  </link>")?;
    }
    for j in &model.joints {
        writeln!(s, "  <joint name=\"{}\" type=\"revolute\">", j.name)?;
        writeln!(s, "    {}", origin(&j.origin))?;
        writeln!(s, "    <parent link=\"{}\"/>\n    <child link=\"{}\"/>", model.links[j.parent].name, model.links[j.child].name)?;
        writeln!(s, "    <axis xyz=\"{} {} {}\"/>", j.axis.x, j.axis.y, j.axis.z)?;
        writeln!(
            s,
            "    <limit lower=\"{}\" upper=\"{}\" effort=\"{}\" velocity=\"{}\"/>",
            j.lower, j.upper, j.effort, j.velocity
        )?;
        writeln!(s, "  </joint>")?;
    }
    writeln!(s, "</robot>")?;
    Ok(s)
}
