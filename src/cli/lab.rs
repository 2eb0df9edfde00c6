//! `dldl lab`, `dldl export`, and what `cargo run --release` does with no arguments.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use super::PhysicsArgs;
use crate::lab::app::{run_window, Msaa, Viewer, WindowOptions};
use crate::lab::offscreen::run_offscreen;
use crate::lab::controls::{check_exists, default_checkpoint};
use crate::lab::{Controls, LatentChoice};
use crate::sim::scene::default_scene_path;
use crate::viz::Sink;
use re_viewer::external::re_memory::MemoryLimit;

#[derive(clap::Args, Debug)]
pub struct LabArgs {
    /// Robot: g1 or h1_2 (default: the --checkpoint's robot, else g1).
    #[arg(long)]
    pub robot: Option<String>,
    /// Task (zone): open, side or sneak (default: the --checkpoint's task, else open).
    #[arg(long)]
    pub task: Option<String>,
    /// Checkpoint to act with (default: the shipped model for robot and task, if any).
    #[arg(long, conflicts_with = "no_checkpoint")]
    pub checkpoint: Option<PathBuf>,
    /// Start with Phi alone, no policy.
    #[arg(long)]
    pub no_checkpoint: bool,
    /// `random` or the index of a latent-library entry [default: the first entry of an
    /// episode that ran its full length]
    #[arg(long, conflicts_with = "no_checkpoint")]
    pub latent: Option<String>,
    /// Start a second robot from the same start with this latent (`random` or an index).
    #[arg(long)]
    pub second: Option<String>,
    /// The baseline covariance exponent x (Sigma_Phi = exp(x) I), -6..0 as the panel's slider
    /// [default: -3.6; -4.8 for the G1 on side and the H1-2 on open, whose starting latents fall at -3.6]
    #[arg(long, allow_hyphen_values = true)]
    pub x: Option<f64>,
    /// Episode length (simulated seconds; 40 s is `dldl eval`'s 2000 steps).
    #[arg(long, default_value_t = 40.0)]
    pub seconds: f64,
    /// Simulated seconds per wall second at the start, 0.1..10 as the panel's slider (`inf`:
    /// as fast as it runs).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Start recording to recordings/lab-*.rrd right away.
    #[arg(long)]
    pub record: bool,
    /// The viewer: embedded in the lab window, or a Rerun viewer outside it, the panel
    /// then in a window of its own (`spawn`, also called `external`: the viewer already
    /// listening on Rerun's default port, else `rerun` started from PATH; `connect`:
    /// the one at --connect).
    #[arg(long, value_enum, default_value_t = ViewerArg::Embedded)]
    pub viewer: ViewerArg,
    /// With `--viewer connect`: the viewer's address.
    #[arg(long, default_value = "rerun+http://127.0.0.1:9876/proxy")]
    pub connect: String,
    /// Save a PNG of the window after --screenshot-after seconds, then close (with
    /// --quit-after, at that time instead; offscreen it must be later).
    #[arg(long)]
    pub screenshot: Option<PathBuf>,
    /// Seconds after the window opens that --screenshot is taken.
    #[arg(long, default_value_t = 10.0, requires = "screenshot")]
    pub screenshot_after: f64,
    /// Close after this many seconds and print the frame times.
    #[arg(long)]
    pub quit_after: Option<f64>,
    /// The lab window's size with the embedded viewer, WIDTHxHEIGHT in logical points
    /// [default: the size it had when last closed; 1600x1000 the first time]
    #[arg(long, value_parser = parse_size)]
    pub size: Option<[f32; 2]>,
    /// The viewer's multisampling (auto: off on a software rasterizer such as lavapipe).
    #[arg(long, value_enum, default_value_t = Msaa::Auto)]
    pub msaa: Msaa,
    /// The embedded viewer's memory limit for this run, e.g. `4GB` or `25%` of RAM:
    /// past it the viewer drops data, the oldest first (docs/lab.md: a plot can
    /// go blank). One G1 at full speed fills about 2 GB a minute [default: the
    /// viewer's own setting, 75 % of RAM unless changed in its settings]
    #[arg(long, value_parser = parse_memory_limit)]
    pub memory_limit: Option<MemoryLimit>,
    /// About how many robot steps a wall second the viewer gets in full (poses,
    /// markers, plots), or `all`. When the loop runs over twice this (full speed, or
    /// two robots fast), the viewer gets one step in k (k = the loop's robot steps a
    /// second over this, rounded down; so between this and twice it) and every step's
    /// events. The session's scores and the record toggle's file always take every step.
    #[arg(long, default_value_t = ViewerRate::default(), value_parser = parse_viewer_rate)]
    pub viewer_rate: ViewerRate,
    /// Draw the lab offscreen, with no window and no display: the same app, its frames
    /// drawn back to back on the GPU (or lavapipe) and waited for, for --quit-after
    /// seconds (or, without it, until --screenshot is taken); then the frame times,
    /// with the drawing's own. For measuring the window's frame time where no display
    /// can be had.
    #[arg(long)]
    pub offscreen: bool,
    #[command(flatten)]
    pub physics: PhysicsArgs,
}

/// `--viewer-rate`: robot steps a wall second, `None` for `all`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewerRate(pub Option<f64>);

impl Default for ViewerRate {
    fn default() -> Self {
        Self(Some(crate::lab::sim_loop::VIEWER_RATE))
    }
}

impl std::fmt::Display for ViewerRate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.0 {
            Some(r) => write!(f, "{r}"),
            None => f.write_str("all"),
        }
    }
}

fn parse_viewer_rate(s: &str) -> Result<ViewerRate, String> {
    match s.trim() {
        "all" => Ok(ViewerRate(None)),
        v => match v.parse::<f64>() {
            Ok(r) if r.is_finite() && r > 0.0 => Ok(ViewerRate(Some(r))),
            _ => Err(format!("'{s}' is not a positive number of robot steps a second, nor `all`")),
        },
    }
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq)]
pub enum ViewerArg {
    Embedded,
    #[value(alias = "external")]
    Spawn,
    Connect,
}

/// The flags' values that no window could take: said before one opens.
fn check_args(a: &LabArgs) -> Result<()> {
    if a.offscreen && a.viewer != ViewerArg::Embedded {
        let name = clap::ValueEnum::to_possible_value(&a.viewer).map(|v| v.get_name().to_string()).unwrap_or_default();
        bail!("--offscreen draws the embedded viewer; with --viewer {name} there is only the panel's window");
    }
    if a.offscreen && a.quit_after.is_none() && a.screenshot.is_none() {
        bail!("the offscreen lab needs --quit-after S (or --screenshot F): it has no window to close");
    }
    if a.memory_limit.is_some() && a.viewer != ViewerArg::Embedded {
        bail!("--memory-limit is the embedded viewer's; a viewer outside the window has its own (`rerun --memory-limit`)");
    }
    // The loop would fail at its first pass, shown only in the panel.
    if let Some(robot) = &a.robot {
        crate::robot::Robot::by_name(robot).context("--robot")?;
    }
    if let Some(task) = &a.task {
        crate::sim::scene::Scene::load(&default_scene_path(), 1.0, Some(task)).context("--task")?;
    }
    if let Some(p) = &a.screenshot {
        crate::fsutil::check_output("--screenshot", p, "png", &[])?;
    }
    let params = a.physics.params();
    params.validate()?;
    crate::control::episode::control_steps_for("--seconds", a.seconds, params.control_hz)?;
    for (flag, v) in [("--quit-after", a.quit_after), ("--screenshot-after", Some(a.screenshot_after))] {
        if v.is_some_and(|s| !(s.is_finite() && s >= 0.0)) {
            bail!("{flag} {} is not a number of seconds", v.unwrap_or_default());
        }
    }
    use crate::lab::panel::{SPEED_RANGE, X_RANGE};
    if let Some(x) = a.x.filter(|x| !X_RANGE.contains(x)) {
        bail!("--x {x} is outside the panel's slider, {}..{} (Sigma_Phi = exp(x) I)", X_RANGE.start(), X_RANGE.end());
    }
    if !(SPEED_RANGE.contains(&a.speed) || a.speed == f64::INFINITY) {
        bail!("--speed {} is outside the panel's slider, {}..{} x real time, or `inf` (as fast as it runs)", a.speed, SPEED_RANGE.start(), SPEED_RANGE.end());
    }
    Ok(())
}

pub fn lab(a: LabArgs) -> Result<()> {
    check_args(&a)?;
    // A checkpoint named at the start must load: the panel would run Phi alone.
    let load = |p: &Path| check_exists(p).and_then(|()| crate::lab::model::Model::load(p));
    let named = a.checkpoint.as_deref().filter(|_| !a.no_checkpoint).map(load).transpose()?;
    let robot = lab_robot(a.robot.as_deref(), named.as_ref().map(|m| m.robot.as_str()), named.as_ref().map(|m| m.path.as_path()))?;
    // The named checkpoint's zone unless --task is given, as `record` takes it (one the
    // warehouse lacks, an imported log's "real", gives open); its robot checked before
    // the window (the loop would fail at its first pass, shown only in the panel).
    let task = zone_task(a.task.as_deref(), named.as_ref().map(|m| m.task.as_str()));
    if let Some(m) = &named {
        crate::robot::Robot::by_name(&robot).with_context(|| format!("the robot of {}", m.path.display()))?;
    }
    let checkpoint = if a.no_checkpoint { None } else { a.checkpoint.clone().or_else(|| default_checkpoint(&robot, &task)) };
    let model = match named {
        Some(m) => Some(m),
        None => checkpoint.as_deref().map(load).transpose()?,
    };
    let mut c = Controls::new(&robot, &task, checkpoint);
    c.x = a.x.unwrap_or(c.x);
    c.speed = a.speed;
    c.record = a.record;
    c.latent = match &a.latent {
        Some(s) => LatentChoice::parse(s, 0)?,
        // A model with no library it can use starts on a random latent (seed 0), not
        // on an entry it does not have.
        None if model.as_ref().is_some_and(|m| m.library.is_none()) => LatentChoice::Random(0),
        None => LatentChoice::Library(crate::lab::default_latent(model.as_ref().and_then(|m| m.library.as_ref()))),
    };
    c.second = a.second.as_deref().map(|s| LatentChoice::parse(s, 1)).transpose()?;
    // A latent asked for must be one the model has (the panel would run z = 0); with
    // none asked for, a model with no library runs as before, its panel saying so.
    if let Some(m) = &model {
        if a.latent.is_some() {
            m.check_asked(&c.latent).and_then(|()| m.latent(&c.latent)).context("--latent")?;
        }
        c.second.as_ref().map(|b| m.check_asked(b).and_then(|()| m.latent(b))).transpose().context("--second")?;
    }
    let viewer = match a.viewer {
        ViewerArg::Embedded => Viewer::Embedded,
        ViewerArg::Spawn => Viewer::External(Sink::Spawn),
        ViewerArg::Connect => Viewer::External(Sink::Connect(a.connect.clone())),
    };
    let screenshot = a.screenshot.clone().map(|p| (p, a.screenshot_after));
    let opts = WindowOptions { viewer, screenshot, quit_after: a.quit_after, scene: default_scene_path(), params: a.physics.params(), episode_seconds: a.seconds, size: a.size, msaa: a.msaa, memory_limit: a.memory_limit, viewer_rate: a.viewer_rate.0, model };
    if a.offscreen {
        return run_offscreen(c, opts);
    }
    if !crate::lab::has_display() {
        bail!("no display (DISPLAY / WAYLAND_DISPLAY unset): use `dldl record --checkpoint ...` for a headless recording, run under Xvfb, or `dldl lab --offscreen --quit-after S` for the frame times with no window");
    }
    run_window(c, opts)
}

/// The zone the lab and `record` run: `--task` if given, else the checkpoint's task if
/// it is one of the warehouse's zones (an imported log's "real" is not), else open.
pub(super) fn zone_task(given: Option<&str>, checkpoints: Option<&str>) -> String {
    given.or(checkpoints.filter(|t| crate::sim::scene::TASKS.contains(t))).unwrap_or("open").to_string()
}

/// The lab's robot: `--robot` if given, else the named checkpoint's, else g1. A
/// `--robot` that is not the checkpoint's is refused, as `record` refuses it (the panel
/// would run Phi alone, saying so only there).
pub(super) fn lab_robot(given: Option<&str>, checkpoints: Option<&str>, path: Option<&Path>) -> Result<String> {
    match (given, checkpoints) {
        (Some(r), Some(m)) if r != m => bail!("--robot {r}, but checkpoint {} is for robot '{m}' (give --robot {m}, or leave it out)", path.map_or(String::new(), |p| p.display().to_string())),
        (Some(r), _) => Ok(r.to_string()),
        (None, Some(m)) => Ok(m.to_string()),
        (None, None) => Ok("g1".to_string()),
    }
}

/// `--memory-limit`: what the Rerun viewer's own `--memory-limit` takes (`4GB`, `25%`).
fn parse_memory_limit(s: &str) -> Result<MemoryLimit, String> {
    match MemoryLimit::parse(s) {
        // Zero is no budget at all (the viewer would purge on every frame).
        Ok(m) if m.as_bytes() == 0 => Err(format!("'{s}': the limit must be more than 0")),
        Ok(m) => Ok(m),
        Err(e) => Err(format!("'{s}': {e}")),
    }
}

/// `--size`: WIDTHxHEIGHT, at least re_viewer's smallest window (320x450).
fn parse_size(s: &str) -> Result<[f32; 2], String> {
    let bad = || format!("'{s}' is not WIDTHxHEIGHT with width 320-10000 and height 450-10000, e.g. 1280x800");
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let side = |v: &str, min: u32| v.trim().parse::<u32>().ok().filter(|v| (min..=10_000).contains(v)).map(|v| v as f32);
    Ok([side(w, 320).ok_or_else(bad)?, side(h, 450).ok_or_else(bad)?])
}

/// `cargo run --release` with no arguments: the lab on the shipped default; with no
/// display, a short recording of the same thing.
pub fn default_run() -> Result<()> {
    let model = crate::lab::default_model();
    let k = crate::lab::default_latent_of(&model)?;
    if crate::lab::has_display() {
        println!("opening the lab: G1, open zone, {}, library latent {k} (`dldl lab --help` for more)", model.display());
        return lab(LabArgs {
            robot: Some("g1".into()),
            task: Some("open".into()),
            checkpoint: Some(model),
            no_checkpoint: false,
            latent: Some(k.to_string()),
            second: None,
            x: None,
            seconds: 40.0,
            speed: 1.0,
            record: false,
            viewer: ViewerArg::Embedded,
            connect: String::new(),
            screenshot: None,
            screenshot_after: 10.0,
            quit_after: None,
            size: None,
            msaa: Msaa::Auto,
            memory_limit: None,
            viewer_rate: ViewerRate::default(),
            offscreen: false,
            physics: PhysicsArgs::default(),
        });
    }
    // Literally `dldl record` (the CI path), with the lab's defaults.
    #[derive(clap::Parser)]
    struct Record {
        #[command(flatten)]
        args: super::record::RecordArgs,
    }
    let out = "recordings/lab-default.rrd";
    let x = crate::lab::controls::starting_x("g1", "open").to_string();
    println!("no display: recording 10 s of the lab's default (G1, open zone, {}, library latent {k}, x {x}) instead", model.display());
    let argv = ["record", "--checkpoint", &model.display().to_string(), "--task", "open", "--latent", &k.to_string(), "--x", &x, "--seconds", "10", "--out", out];
    let Record { args } = <Record as clap::Parser>::try_parse_from(argv).context("the default recording's arguments")?;
    super::record::record(args)
}

#[derive(clap::Args, Debug)]
pub struct ExportArgs {
    /// A training checkpoint; or an exported model, written again as `export` writes
    /// today (biases in f32, the data's digest), acting the same.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// The acting-only model to write (policy in f16 + normaliser); its latent library
    /// is copied beside it.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn export(a: ExportArgs) -> Result<()> {
    // Over the exported model it reads is fine: it is read whole first.
    crate::fsutil::check_output("--out", &a.out, "safetensors", &[])?;
    let ck = crate::learn::Checkpoint::read(&a.checkpoint)?;
    // Up to T_init only the inference networks train: the policy is as initialised.
    if let Some(why) = ck.untrained(&a.checkpoint) {
        bail!("{why} (train on, or export a later checkpoint)");
    }
    // The library is read before anything is written: a model must not land beside
    // a library it cannot have.
    let lib = crate::eval::sweep::library_path(&a.checkpoint);
    let library = lib.exists().then(|| crate::learn::encode::LatentLibrary::load_for(&lib, &a.checkpoint, &ck)).transpose()?;
    if library.as_ref().is_some_and(|l| l.episodes.is_empty()) {
        bail!("{}: the latent library holds no entry (encoded from an empty dataset?): encode it again before shipping the model", lib.display());
    }
    // Export drops what training needs: it never writes over a training checkpoint
    // (the one it reads included).
    if a.out.exists() {
        match crate::learn::Checkpoint::read(&a.out).map(|c| c.acting_only) {
            Ok(true) => {}
            Ok(false) => bail!("--out {} exists and is not an exported model (`dldl export` writes only over one); choose another path", a.out.display()),
            // A corrupt earlier export is said as what it is, not as a training checkpoint.
            Err(e) => bail!("--out {} exists and does not read as an exported model (`dldl export` writes only over one): {e:#}; remove it or choose another path", a.out.display()),
        }
    }
    // The model's library goes beside it, or an old one there goes: either only over
    // a latent library (export had replaced a stray NAME.latents.json).
    let out_library = crate::eval::sweep::library_path(&a.out);
    crate::fsutil::check_not_folder(&out_library)?;
    if out_library.exists() && !crate::fsutil::json_with_keys(&out_library, &["checkpoint", "episodes"]) {
        bail!("{} exists and is not a latent library (export writes or removes only one beside the model): move it or choose another --out", out_library.display());
    }
    // The library is staged before the model is written, and put in place after: a
    // disk that fills between them had left a new model without its library.
    let library = library.map(|mut l| {
        l.checkpoint = a.out.display().to_string();
        l
    });
    crate::fsutil::create_parent(&a.out)?;
    let staged = library.as_ref().map(|l| l.stage(&out_library)).transpose()?;
    ck.export_acting(&a.out)?;
    let bytes = std::fs::metadata(&a.out).map(|m| m.len()).unwrap_or(0);
    let size = if bytes >= 1_000_000 { format!("{:.1} MB", bytes as f64 / 1e6) } else { format!("{:.0} kB", bytes as f64 / 1e3) };
    println!("wrote {} ({size}: the policy, its weights in f16, and the normaliser)", a.out.display());
    if let (Some(library), Some(staged)) = (library, staged) {
        staged.put_in_place()?;
        println!("wrote {} ({} latents)", out_library.display(), library.episodes.len());
    } else {
        if ck.config.latent_free {
            println!("no latent library: an AWAC (latent-free) model takes no latent");
        } else {
            println!("no latent library at {} (run `dldl encode` first to ship one)", lib.display());
        }
        // One left from the model this export replaced is that model's, not this one's.
        if out_library.exists() {
            std::fs::remove_file(&out_library).with_context(|| format!("cannot remove {}, the replaced model's latent library", out_library.display()))?;
            println!("removed {}: it was the replaced model's latent library", out_library.display());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    /// The checkpoint's robot when none is given (an H1-2 model was refused against the
    /// default g1), a given one that differs refused.
    #[test]
    fn the_labs_robot_is_the_checkpoints_unless_given() {
        use super::lab_robot;
        assert_eq!(lab_robot(None, Some("h1_2"), None).unwrap(), "h1_2");
        assert_eq!(lab_robot(None, None, None).unwrap(), "g1");
        assert_eq!(lab_robot(Some("h1_2"), None, None).unwrap(), "h1_2");
        let e = format!("{:#}", lab_robot(Some("g1"), Some("h1_2"), Some(std::path::Path::new("h.safetensors"))).unwrap_err());
        assert!(e.contains("--robot g1, but checkpoint h.safetensors is for robot 'h1_2'"), "{e}");
    }

    #[test]
    fn window_sizes_parse_or_say_why() {
        assert_eq!(super::parse_size("1280x800"), Ok([1280.0, 800.0]));
        assert_eq!(super::parse_size("960X600"), Ok([960.0, 600.0]));
        assert_eq!(super::parse_size("320x450"), Ok([320.0, 450.0]));
        for bad in ["1280", "1280x", "x800", "12x800", "800x300", "1280x-800", "wide x tall", "1280x800x2"] {
            let e = super::parse_size(bad).unwrap_err();
            assert!(e.contains(bad) && e.contains("WIDTHxHEIGHT"), "{bad}: {e}");
        }
    }

    /// `dldl lab ARGV...` parsed.
    fn parse(argv: &[&str]) -> Result<super::LabArgs, clap::Error> {
        #[derive(clap::Parser)]
        struct Lab {
            #[command(flatten)]
            args: super::LabArgs,
        }
        <Lab as clap::Parser>::try_parse_from(std::iter::once("lab").chain(argv.iter().copied())).map(|l| l.args)
    }

    #[test]
    fn an_x_or_speed_the_panels_sliders_cannot_show_is_an_error() {
        for (flag, value, says) in [("--x", "5", "-6..0"), ("--x", "-7", "-6..0"), ("--x", "NaN", "-6..0"), ("--speed", "50", "0.1..10"), ("--speed", "0", "0.1..10")] {
            let e = super::check_args(&parse(&[flag, value]).unwrap()).unwrap_err().to_string();
            assert!(e.contains(flag) && e.contains(says), "{flag} {value}: {e}");
        }
        for ok in [["--x", "-6"], ["--x", "0"], ["--speed", "inf"], ["--speed", "0.1"]] {
            super::check_args(&parse(&ok).unwrap()).unwrap();
        }
    }

    #[test]
    fn viewer_external_is_another_name_for_spawn() {
        let viewer = |v: &str| parse(&["--viewer", v]).map(|a| a.viewer);
        assert_eq!(viewer("external").unwrap(), super::ViewerArg::Spawn);
        assert_eq!(viewer("connect").unwrap(), super::ViewerArg::Connect);
        assert!(viewer("elsewhere").is_err());
    }

    #[test]
    fn a_memory_limit_parses_as_the_viewer_takes_it_and_is_the_embedded_viewers() {
        let a = parse(&["--memory-limit", "4GB"]).unwrap();
        assert_eq!(a.memory_limit.map(|m| m.as_bytes()), Some(4_000_000_000));
        assert!(parse(&["--memory-limit", "25%"]).unwrap().memory_limit.is_some());
        for bad in ["lots", "0", "101%"] {
            let e = parse(&["--memory-limit", bad]).err().unwrap().to_string();
            assert!(e.contains(&format!("'{bad}'")), "{e}");
        }
        let e = super::check_args(&parse(&["--memory-limit", "4GB", "--viewer", "spawn"]).unwrap()).unwrap_err();
        assert!(format!("{e}").contains("embedded viewer's"), "{e}");
    }

    #[test]
    fn the_viewer_rate_defaults_to_the_labs_and_takes_all_or_a_positive_number() {
        assert_eq!(parse(&[]).unwrap().viewer_rate, super::ViewerRate::default());
        assert_eq!(parse(&["--viewer-rate", "all"]).unwrap().viewer_rate.0, None);
        assert_eq!(parse(&["--viewer-rate", "120"]).unwrap().viewer_rate.0, Some(120.0));
        for bad in ["0", "-5", "fast", "inf"] {
            let e = parse(&["--viewer-rate", bad]).err().unwrap().to_string();
            assert!(e.contains(&format!("'{bad}'")), "{e}");
        }
    }
}
