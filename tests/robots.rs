//! Our robot files against Unitree's official models, and the loader on bad input.

use std::path::{Path, PathBuf};

use dldl::robot::{convert, urdf, Geom, Robot, RobotModel};
use nalgebra::Isometry3;

fn reference(file: &str) -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/reference/unitree").join(file);
    assert!(p.exists(), "official model {} is missing (shared/ must sit beside the checkout)", p.display());
    p
}

fn official(robot: &str) -> RobotModel {
    match robot {
        "g1" => urdf::load(&reference("g1_23dof.urdf"), &Default::default()).unwrap(),
        "h1_2" => {
            let cfg = Robot::by_name("h1_2").unwrap().config;
            urdf::load(&reference("h1_2.urdf"), &cfg.convert.unwrap().load_options()).unwrap()
        }
        _ => unreachable!(),
    }
}

#[test]
fn total_mass_matches_the_official_models() {
    for (name, expected) in [("g1", 34.1), ("h1_2", 67.0)] {
        let ours = Robot::by_name(name).unwrap().model.total_mass();
        let theirs = official(name).total_mass();
        assert!((ours - expected).abs() / expected < 0.01, "{name}: {ours} kg vs {expected} kg");
        assert!((ours - theirs).abs() / theirs < 1e-6, "{name}: {ours} kg vs official {theirs} kg");
    }
}

#[test]
fn joints_names_order_and_limits_match_the_official_models() {
    for (name, dof) in [("g1", 23), ("h1_2", 27)] {
        let ours = Robot::by_name(name).unwrap().model;
        let theirs = official(name);
        assert_eq!(ours.joints.len(), dof, "{name}");
        assert_eq!(ours.joint_names(), theirs.joint_names(), "{name}");
        for (a, b) in ours.joints.iter().zip(&theirs.joints) {
            assert_eq!((a.lower, a.upper, a.effort, a.velocity), (b.lower, b.upper, b.effort, b.velocity), "{}", a.name);
            assert!((a.axis.into_inner() - b.axis.into_inner()).norm() < 1e-12, "{} axis", a.name);
            assert!((a.origin.translation.vector - b.origin.translation.vector).norm() < 1e-9, "{} origin", a.name);
            assert!(a.origin.rotation.angle_to(&b.origin.rotation) < 1e-9, "{} origin rotation", a.name);
        }
        // Every merged link's inertia carried over.
        assert_eq!(ours.links.len(), theirs.links.len(), "{name}");
        for (a, b) in ours.links.iter().zip(&theirs.links) {
            assert_eq!(a.name, b.name);
            assert!((a.inertial.mass - b.inertial.mass).abs() < 1e-9, "{}", a.name);
            assert!((a.inertial.com - b.inertial.com).norm() < 1e-9, "{}", a.name);
            assert!((a.inertial.inertia - b.inertial.inertia).norm() < 1e-9, "{}", a.name);
        }
    }
}

#[test]
fn shipped_urdfs_are_what_convert_makes_of_the_official_ones() {
    for (name, file) in [("g1", "g1_23dof.urdf"), ("h1_2", "h1_2.urdf")] {
        let robot = Robot::by_name(name).unwrap();
        let mut model = official(name);
        convert::to_primitives(&mut model, &robot.config).unwrap();
        let fresh = convert::write_urdf(&model, "").unwrap();
        let shipped = std::fs::read_to_string(robot.config.urdf_path()).unwrap();
        let body = |s: &str| s.lines().filter(|l| !l.starts_with("<!--")).collect::<Vec<_>>().join("\n");
        assert_eq!(body(&fresh), body(&shipped), "{name}: rerun `dldl robot convert --robot {name} --from .../{file}`");
    }
}

#[test]
fn nominal_heights_in_the_config_match_forward_kinematics() {
    for name in ["g1", "h1_2"] {
        let r = Robot::by_name(name).unwrap();
        let poses = r.model.forward_kinematics(&Isometry3::identity(), &r.table.q_default);
        let (lo, hi) = r.model.collision_bounds(&poses);
        assert!((-lo.z - r.config.nominal_pelvis_height).abs() < 0.01, "{name}: pelvis {}", -lo.z);
        assert!((hi.z - lo.z - r.config.nominal_height).abs() < 0.01, "{name}: height {}", hi.z - lo.z);
        // A flat sole: the lowest points of both feet, and of the whole robot, are the
        // undersides of the feet's boxes, level (four corners at the lowest z).
        for f in r.feet {
            let mut corners: Vec<f64> = vec![];
            for s in &r.model.links[f].collisions {
                if let Geom::Box { half } = s.geom {
                    for k in 0..8 {
                        let sign = |bit: usize| if k >> bit & 1 == 1 { 1.0 } else { -1.0 };
                        let c = nalgebra::Point3::new(sign(0) * half.x, sign(1) * half.y, sign(2) * half.z);
                        corners.push((poses[f] * s.pose * c).z);
                    }
                }
            }
            corners.sort_by(f64::total_cmp);
            assert!(corners.len() >= 8, "{name}: foot {f} has a box");
            assert!((corners[0] - lo.z).abs() < 1e-9, "{name}: foot {f}'s box is {} m above the lowest point", corners[0] - lo.z);
            assert!(corners[3] - corners[0] < 1e-3, "{name}: foot {f}'s sole is not level: {:?}", &corners[..4]);
        }
    }
}

#[test]
fn the_official_g1_loads_with_its_meshes_as_hulls() {
    let m = official("g1");
    assert!(m.warnings.is_empty(), "{:?}", m.warnings);
    let hulls = m.links.iter().flat_map(|l| &l.collisions).filter(|s| matches!(s.geom, Geom::Hull { .. })).count();
    assert!(hulls >= 15, "{hulls} mesh hulls");
    // Merging: pelvis_contour_link and head_link are gone into their parents.
    assert!(m.link_index("head_link").is_none());
    assert_eq!(m.frame("head_link").map(|f| m.links[f.link].name.as_str()), Some("torso_link"));
}

#[test]
fn the_official_h1_2_without_meshes_gets_proxies_and_warnings_naming_the_files() {
    // Meshes looked up: the ones not shipped are named in warnings and get proxies.
    let m = urdf::load(&reference("h1_2.urdf"), &Default::default()).unwrap();
    assert_eq!(m.joints.len(), 51, "with the hands");
    let w = m.warnings.iter().find(|w| w.contains("left_elbow_pitch_link.STL")).expect("warning naming the missing mesh");
    assert!(w.contains("left_elbow_pitch_link'"), "{w}");
    let link = &m.links[m.link_index("left_elbow_pitch_link").unwrap()];
    assert!(matches!(link.collisions[0].geom, Geom::Box { .. }), "proxy box for a missing mesh");
    // Meshes off (how our H1-2 is made): every mesh is a proxy, none read.
    let m = official("h1_2");
    assert_eq!(m.joints.len(), 27);
    assert!(m.links.iter().flat_map(|l| &l.collisions).all(|s| !matches!(s.geom, Geom::Hull { .. })));
    assert!(m.warnings.iter().any(|w| w.contains("left_shoulder_pitch_link.STL")), "{:?}", m.warnings);
}

fn load_text(text: &str) -> anyhow::Result<RobotModel> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.urdf");
    std::fs::write(&path, text).unwrap();
    urdf::load(&path, &Default::default())
}

fn err(text: &str) -> String {
    format!("{:#}", load_text(text).expect_err("must fail"))
}

const TWO_LINKS: &str = r#"<robot name="r">
  <link name="a"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <link name="b"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <collision><geometry><mesh filename="nope.STL"/></geometry></collision></link>
  <joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 1 0"/>
    <limit lower="-1" upper="1" effort="10" velocity="5"/></joint>
</robot>"#;

/// Limits that load but are likely slips (degrees for radians, a joint that cannot
/// move, an effort no motor gives) are said; the official models give no such warning.
#[test]
fn implausible_joint_limits_are_said() {
    for (limit, says) in [
        (r#"<limit lower="-170" upper="170" effort="10" velocity="5"/>"#, "joint 'j': limits [-170, 170] rad reach past ±2π (given in degrees?)"),
        (r#"<limit lower="0.5" upper="0.5" effort="10" velocity="5"/>"#, "joint 'j': limits [0.5, 0.5]: it cannot move"),
        (r#"<limit lower="-1" upper="1" effort="1e38" velocity="5"/>"#, "joint 'j': effort limit 1e38 N·m is past 10000 N·m"),
    ] {
        let m = load_text(&TWO_LINKS.replace(r#"<limit lower="-1" upper="1" effort="10" velocity="5"/>"#, limit)).unwrap();
        assert!(m.warnings.iter().any(|w| w.contains(says)), "{:?}", m.warnings);
    }
    let m = load_text(TWO_LINKS).unwrap();
    assert!(!m.warnings.iter().any(|w| w.contains("joint 'j'")), "{:?}", m.warnings);
}

#[test]
fn a_missing_mesh_becomes_a_proxy_with_a_warning_naming_it() {
    let m = load_text(TWO_LINKS).unwrap();
    assert_eq!(m.warnings.len(), 1);
    assert!(m.warnings[0].contains("nope.STL"), "{}", m.warnings[0]);
    assert!(matches!(m.links[1].collisions[0].geom, Geom::Box { .. }));
    // A device is not read (/dev/zero has no end): a proxy too.
    let m = load_text(&TWO_LINKS.replace("nope.STL", "/dev/zero")).unwrap();
    assert!(m.warnings.len() == 1 && m.warnings[0].contains("/dev/zero is not a regular file"), "{:?}", m.warnings);
    assert!(matches!(m.links[1].collisions[0].geom, Geom::Box { .. }));
    // Nor a FIFO, which opening waited on for a writer (a hang).
    #[cfg(unix)]
    {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("fifo.stl");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let text = TWO_LINKS.replace("nope.STL", fifo.to_str().unwrap());
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || tx.send(load_text(&text).map(|m| m.warnings)));
        let warnings = rx.recv_timeout(std::time::Duration::from_secs(20)).expect("loading a URDF whose mesh is a FIFO hung").unwrap();
        assert!(warnings.len() == 1 && warnings[0].contains("fifo.stl is not a regular file"), "{warnings:?}");
    }
    // A flat mesh bounds no solid: the simulation could not build its hull.
    let dir = tempfile::tempdir().unwrap();
    let flat = dir.path().join("flat.stl");
    let [o, x, y, xy] = ["0 0 0", "0.1 0 0", "0 0.1 0", "0.1 0.1 0"];
    let facets: String = [[o, x, y], [x, xy, y]].iter().map(|[a, b, c]| format!("facet normal 0 0 1\nouter loop\nvertex {a}\nvertex {b}\nvertex {c}\nendloop\nendfacet\n")).collect();
    std::fs::write(&flat, format!("solid f\n{facets}endsolid f\n")).unwrap();
    let m = load_text(&TWO_LINKS.replace("nope.STL", flat.to_str().unwrap())).unwrap();
    assert!(m.warnings.len() == 1 && m.warnings[0].contains("flat.stl: its vertices lie on one plane or line") && m.warnings[0].contains("inertia-equivalent box"), "{:?}", m.warnings);
    assert!(matches!(m.links[1].collisions[0].geom, Geom::Box { .. }));
}

#[test]
fn malformed_urdfs_get_errors_naming_the_file_and_the_problem() {
    let truncated = &TWO_LINKS[..TWO_LINKS.len() / 2];
    let e = err(truncated);
    assert!(e.contains("bad.urdf") && e.contains("malformed"), "{e}");
    let e = err(&TWO_LINKS.replace(r#"<child link="b"/>"#, r#"<child link="c"/>"#));
    assert!(e.contains("bad.urdf") && e.contains("unknown link 'c'"), "{e}");
    let e = err(&TWO_LINKS.replace(r#"<link name="b">"#, r#"<link name="a">"#));
    assert!(e.contains("duplicate link 'a'"), "{e}");
    let e = err(&TWO_LINKS.replace("type=\"revolute\"", "type=\"prismatic\""));
    assert!(e.contains("unsupported joint type"), "{e}");
    // parry's contact query panicked on a link scaled to 1e20 m.
    let boxed = TWO_LINKS.replace(r#"<mesh filename="nope.STL"/>"#, r#"<box size="1e20 0.1 0.1"/>"#);
    let e = err(&boxed);
    assert!(e.contains("bad.urdf") && e.contains("box size must be 0.0001 to 10 m"), "{e}");
    // Nor point-sized (the sim ran with a 1e-30 m pelvis).
    let e = err(&TWO_LINKS.replace(r#"<mesh filename="nope.STL"/>"#, r#"<box size="1e-30 0.1 0.1"/>"#));
    assert!(e.contains("bad.urdf") && e.contains("box size must be 0.0001 to 10 m, got 0.000000000"), "{e}");
    let stl = std::env::temp_dir().join(format!("dldl-tiny-{}.stl", std::process::id()));
    // A tetrahedron with 1 m edges along the axes, as ASCII STL.
    let [o, x, y, z] = ["0 0 0", "1 0 0", "0 1 0", "0 0 1"];
    let facets: String = [[o, y, x], [o, x, z], [o, z, y], [x, y, z]].iter().map(|[a, b, c]| format!("facet normal 0 0 0\nouter loop\nvertex {a}\nvertex {b}\nvertex {c}\nendloop\nendfacet\n")).collect();
    std::fs::write(&stl, format!("solid t\n{facets}endsolid t\n")).unwrap();
    let e = err(&TWO_LINKS.replace(r#"<mesh filename="nope.STL"/>"#, &format!(r#"<mesh filename="{}" scale="1e-30 1e-30 1e-30"/>"#, stl.display())));
    std::fs::remove_file(&stl).unwrap();
    assert!(e.contains("bad.urdf") && e.contains("spans 1e-30 m, under 0.0001 m"), "{e}");
    let e = err(&TWO_LINKS.replace(r#"<mesh filename="nope.STL"/>"#, r#"<mesh filename="nope.STL" scale="0 0 0"/>"#));
    assert!(e.contains("bad.urdf") && e.contains("scale [0.0, 0.0, 0.0] must be positive"), "{e}");
    // Finite, but every simulation step turned NaN on it.
    let e = err(&TWO_LINKS.replace(r#"<axis xyz="0 1 0"/>"#, r#"<origin xyz="1e30 0 0"/><axis xyz="0 1 0"/>"#));
    assert!(e.contains("bad.urdf") && e.contains("joint 'j' origin") && e.contains("past 10 m"), "{e}");
    let heavy = TWO_LINKS.replacen(r#"<mass value="1"/>"#, r#"<mass value="1e30"/>"#, 1);
    let e = err(&heavy);
    assert!(e.contains("bad.urdf") && e.contains("link 'a': mass 1e30 kg is past 10000 kg"), "{e}");
    // Tensors no body has: the simulation blew up in its first step on the first.
    let e = err(&TWO_LINKS.replacen(r#"ixy="0""#, r#"ixy="1.0""#, 1));
    assert!(e.contains("bad.urdf") && e.contains("link 'a': no rigid body has this inertia") && e.contains("one is negative"), "{e}");
    let e = err(&TWO_LINKS.replacen(r#"ixx="0.01""#, r#"ixx="100""#, 1));
    assert!(e.contains("bad.urdf") && e.contains("link 'a'") && e.contains("the two smaller sum to less than the largest"), "{e}");
    // A rod's (I1 ~ 0, I2 = I3) and the official hand links' 1e-7 moments are bodies'.
    load_text(&TWO_LINKS.replacen(r#"ixx="0.01""#, r#"ixx="0""#, 1)).unwrap();
    load_text(&TWO_LINKS.replace("0.01", "1e-7")).unwrap();
    let e = err(&TWO_LINKS.replace("effort=\"10\"", "effort=\"0\""));
    assert!(e.contains("effort"), "{e}");
    let e = err(&TWO_LINKS.replace(r#"<axis xyz="0 1 0"/>"#, r#"<axis xyz="0 0 0"/>"#));
    assert!(e.contains("axis"), "{e}");
    let e = err(&TWO_LINKS.replace(r#"lower="-1""#, r#"lower="nan""#));
    assert!(e.contains("limits") || e.contains("malformed"), "{e}");
    // A loop of joints away from the root: each link has one parent, yet they hang off nothing.
    let looped = TWO_LINKS.replace(
        "</robot>",
        r#"<link name="c"/><link name="d"/>
  <joint name="cd" type="fixed"><parent link="c"/><child link="d"/></joint>
  <joint name="dc" type="fixed"><parent link="d"/><child link="c"/></joint>
</robot>"#,
    );
    let e = err(&looped);
    assert!(e.contains("not connected to the root 'a'") && e.ends_with(": c, d"), "{e}");
    let e = err("");
    assert!(e.contains("bad.urdf"), "{e}");
    // urdf-rs parses recursively: 30 000 nested elements overflowed the stack (an abort).
    let deep = format!("<robot name=\"x\">{}{}</robot>", "<a>".repeat(30_000), "</a>".repeat(30_000));
    let e = err(&deep);
    assert!(e.contains("bad.urdf") && e.contains("nested more than 64 deep (at <a>"), "{e}");
    // Nor past what quick-xml refuses and urdf-rs's parser takes (a nameless DOCTYPE).
    let e = err(&format!("<!DOCTYPE >{deep}"));
    assert!(e.contains("bad.urdf") && e.contains("malformed XML at byte"), "{e}");
    let e = format!("{:#}", urdf::load(Path::new("/nonexistent/x.urdf"), &Default::default()).unwrap_err());
    assert!(e.contains("/nonexistent/x.urdf"), "{e}");
}

#[test]
fn robot_configs_that_do_not_fit_are_clear_errors() {
    let e = format!("{:#}", Robot::by_name("t800").unwrap_err());
    assert!(e.contains("unknown robot 't800'"), "{e}");
    let dir = tempfile::tempdir().unwrap();
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("robots/g1/robot.toml");
    let text = std::fs::read_to_string(src).unwrap();
    let cfg = dir.path().join("robot.toml");
    // The URDF beside it: the gain bounds are checked per joint, against the model.
    std::fs::copy(Path::new(env!("CARGO_MANIFEST_DIR")).join("robots/g1/g1.urdf"), dir.path().join("g1.urdf")).unwrap();
    std::fs::write(&cfg, text.replace("urdf = \"g1.urdf\"", "urdf = \"g1.urdf\"\nbogus = 1")).unwrap();
    let e = format!("{:#}", Robot::from_config(&cfg).unwrap_err());
    assert!(e.contains("robot.toml") && e.contains("bogus"), "{e}");
    for (from, to, says) in [
        ("nominal_height = 1.315", "nominal_height = nan", "nominal_height"),
        ("nominal_height = 1.315", "nominal_height = 1315", "nominal_height 1315 m is not a robot height (0.1 to 5 m; in metres, not millimetres)"),
        ("nominal_pelvis_height = 0.784", "nominal_pelvis_height = 2.0", "nominal_pelvis_height"),
        ("bottom = -0.035", "bottom = inf", "sole"),
        ("thickness = 0.02", "thickness = 1e30", "sole: 1e30 m is past 10 m"),
        ("max_tilt_deg = 45.0", "max_tilt_deg = 0.0", "fall"),
        ("min_base_height = 0.30", "min_base_height = inf", "fall"),
        ("min_base_height = 0.30", "min_base_height = 5.0", "fall: min_base_height 5 m is not below nominal_pelvis_height 0.784 m"),
        // Names that match nothing: the legs walked at standing gains and fell.
        ("legs = [\"hip\", \"knee\", \"ankle\"]", "legs = [\"hip\", \"nosuch\"]", "[walking] legs entry 'nosuch' matches no joint of"),
        ("match = [\"pelvis\", \"torso\"]", "match = [\"pelvis\", \"tosro\"]", "collision group 'trunk': match 'tosro' matches no link of"),
        ("q = 0.3,  kp = 150.0", "q = 0.3,  kp = inf", "gains must be finite"),
        // A second entry of one match never sets a joint (the first does).
        ("  { match = \"hip_roll\",", "  { match = \"hip_pitch\",", "[[joints]] match 'hip_pitch' is given twice"),
        ("  { match = \"hip_roll\",", "  { match = \"hip_pitch_joint\",", "[[joints]] match 'hip_pitch_joint' comes after 'hip_pitch'"),
        // Finite, but stiffer than the simulation steps (the knee walks at 2x and 8x).
        ("q = 0.3,  kp = 150.0", "q = 0.3,  kp = 1500.0", "joint 'left_knee_joint' (group 'knee'): kp 1500, 3000 walking (2x) is past 2000 N m/rad"),
        ("q = 0.3,  kp = 150.0, kd = 4.0", "q = 0.3,  kp = 150.0, kd = 101.0", "(group 'knee'): kd 101, 808 walking (8x) is past 800 N m s/rad"),
        ("match = \"waist\",       q = 0.0,  kp = 300.0", "match = \"waist\",       q = 0.0,  kp = 2001.0", "joint 'waist_yaw_joint' (group 'waist'): kp 2001 is past 2000"),
        ("solver_iterations = 1", "solver_iterations = 0", "solver_iterations"),
        ("step_duration = [0.36, 0.5]", "step_duration = [0.5, 0.36]", "gait.step_duration"),
        ("double_support = [0.1, 0.3]", "double_support = [0.1, 0.9]", "gait.double_support"),
    ] {
        assert!(text.contains(from), "{from}");
        std::fs::write(&cfg, text.replace(from, to)).unwrap();
        let e = format!("{:#}", Robot::from_config(&cfg).unwrap_err());
        assert!(e.contains("robot.toml") && e.contains(says), "{to}: {e}");
    }
    // The walking scales are the legs' alone: a waist at 1200 runs at 1200, and loads.
    std::fs::write(&cfg, text.replace("match = \"waist\",       q = 0.0,  kp = 300.0", "match = \"waist\",       q = 0.0,  kp = 1200.0")).unwrap();
    Robot::from_config(&cfg).unwrap();
}

/// A scratch robots folder (for `DLDL_ROBOTS`) holding `g1/` with the shipped
/// robot.toml, and the shipped folder (for the URDF, as is or edited).
fn scratch_g1() -> (tempfile::TempDir, std::path::PathBuf, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let g1 = dir.path().join("g1");
    std::fs::create_dir(&g1).unwrap();
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("robots/g1");
    std::fs::copy(shipped.join("robot.toml"), g1.join("robot.toml")).unwrap();
    (dir, g1, shipped)
}

/// A robots folder whose g1 file names itself h1_2 is refused: files, checkpoints and
/// datasets would carry the wrong name.
#[test]
fn a_robot_file_must_carry_its_folders_name() {
    let (dir, g1, shipped) = scratch_g1();
    std::fs::copy(shipped.join("g1.urdf"), g1.join("g1.urdf")).unwrap();
    let text = std::fs::read_to_string(g1.join("robot.toml")).unwrap();
    std::fs::write(g1.join("robot.toml"), text.replace("name = \"g1\"", "name = \"h1_2\"")).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_dldl")).args(["robot", "info", "--robot", "g1"]).env("DLDL_ROBOTS", dir.path()).output().unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && e.contains("its name is 'h1_2', but it is robot 'g1's file"), "{e}");
    // Feet are two links, neither the base.
    for feet in [r#"["pelvis", "right_ankle_roll_link"]"#, r#"["left_ankle_roll_link", "left_ankle_roll_link"]"#] {
        std::fs::write(g1.join("robot.toml"), text.replace(r#"["left_ankle_roll_link", "right_ankle_roll_link"]"#, feet)).unwrap();
        let e = format!("{:#}", Robot::from_config(&g1.join("robot.toml")).unwrap_err());
        assert!(e.contains("robot.toml") && e.contains("must be two links other than the base 'pelvis'"), "{feet}: {e}");
    }
}

/// What loading worked around is said by every command that simulates the robot,
/// once (only `robot info` had said a missing mesh's proxy box).
#[test]
fn a_missing_mesh_is_said_once_by_the_commands_that_simulate_the_robot() {
    let (dir, g1, shipped) = scratch_g1();
    // The pelvis's collision box becomes a mesh that is not there.
    let urdf = std::fs::read_to_string(shipped.join("g1.urdf")).unwrap();
    let pelvis = urdf.find("<link name=\"pelvis\"").unwrap();
    let boxed = pelvis + urdf[pelvis..].find("<collision").unwrap();
    let from = boxed + urdf[boxed..].find("<box").unwrap();
    let to = from + urdf[from..].find("/>").unwrap() + 2;
    std::fs::write(g1.join("g1.urdf"), format!("{}<mesh filename=\"meshes/nothere.STL\"/>{}", &urdf[..from], &urdf[to..])).unwrap();
    for args in [&["stand", "--seconds", "0.1"][..], &["robot", "info", "--robot", "g1"]] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_dldl")).args(args).env("DLDL_ROBOTS", dir.path()).env_remove("RUST_LOG").output().unwrap();
        let e = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{args:?}: {e}");
        let said = format!("{e}{}", String::from_utf8_lossy(&out.stdout)).matches("nothere.STL unusable").count();
        assert!(said == 1 && e.contains("robot g1 (") && e.contains("using an inertia-equivalent box"), "{args:?} said it {said} times: {e}");
    }
}
