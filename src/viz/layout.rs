//! The default layouts' parts: the blueprint, where 3-D views' cameras start, how
//! plots draw, and sending it all to a stream (re_sdk's builder sets no view property).

use anyhow::{Context, Result};
use rerun::blueprint::{Blueprint, ContainerLike, Horizontal, Spatial3DView, TextLogView, TimePanel, TimeSeriesView, Vertical};
use rerun::{RecordingStream, RecordingStreamBuilder};

use super::{paths, APP_ID};

/// The default layout: 3-D scene left, its `camera` an eye to start at and the
/// entity to follow then ([`super::follow`]; with none, the viewer's choice), the events
/// (contacts, falls) below it; commanded vs achieved velocity (`walking`: a standing
/// robot has none), base velocity, height and joints right.
pub fn blueprint(camera: Option<(Eye, String)>, walking: bool) -> Layout {
    let mut eyes = vec![];
    let mut plots: Vec<ContainerLike> = vec![];
    let mut shares = vec![];
    let mut looks = vec![];
    let (events, text_logs) = events_view();
    if walking {
        let velocity = TimeSeriesView::new("Commanded vs achieved velocity").with_origin(paths::VELOCITY_PLOTS).into();
        looks.extend(PlotLook::velocity(&velocity, true));
        plots.push(velocity);
        shares.push(2.0);
    }
    plots.extend([
        TimeSeriesView::new("Base velocity").with_origin(paths::BASE_PLOTS).into(),
        TimeSeriesView::new("Base height").with_origin(paths::HEIGHT_PLOTS).into(),
        TimeSeriesView::new("Joint positions").with_origin(paths::JOINT_PLOTS).into(),
    ]);
    shares.extend([2.0, 1.0, 2.0]);
    let blueprint = Blueprint::new(Horizontal::new([
        Vertical::new([view_with_eye(Spatial3DView::new("Warehouse").with_origin(paths::WORLD), camera, &mut eyes), events]).with_row_shares([5.0, 1.0]).into(),
        Vertical::new(plots).with_row_shares(shares).into(),
    ])
    .with_column_shares([3.0, 2.0]))
    .with_time_panel(TimePanel::new().with_timeline(paths::SIM_TIME));
    Layout { blueprint, eyes, plots: looks, text_logs }
}

/// Where a 3-D view's camera starts: its position and the point it looks at (and
/// orbits), world frame, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Eye {
    pub position: [f32; 3],
    pub target: [f32; 3],
}

impl Eye {
    /// A task's camera (`sim::Task::view`).
    pub fn of_task(task: &crate::sim::scene::Task) -> Option<Self> {
        let p = |v: &nalgebra::Point3<f64>| [v.x as f32, v.y as f32, v.z as f32];
        task.view.as_ref().map(|(eye, target)| Eye { position: p(eye), target: p(target) })
    }
}

/// A blueprint and where its 3-D views' cameras start. re_sdk 0.36's blueprint builder
/// sets no 3-D view property, so [`send_layout`] adds the eyes as rows of the
/// blueprint's own store, where the viewer reads a view's properties.
pub struct Layout {
    pub blueprint: Blueprint,
    pub eyes: Vec<ViewEye>,
    /// How some time series views draw (their legend, their y range): set as the eyes
    /// are, the builder having no view properties either.
    pub plots: Vec<PlotLook>,
    /// Text log views (blueprint paths) drawn without their entity path column: every
    /// event is at one path, and the column took the width the messages need.
    pub text_logs: Vec<rerun::EntityPath>,
}

/// A time series view's legend and y range.
#[derive(Clone, Debug, PartialEq)]
pub struct PlotLook {
    /// The view's blueprint path.
    pub view: rerun::EntityPath,
    /// The corner the legend sits in; none: no legend (series told apart by colour and
    /// named on hover, where a legend would cover the plot).
    pub legend: Option<rerun::blueprint::components::Corner2D>,
    /// The y axis's range at the start (zoomable), instead of the data's: one series'
    /// spikes (a falling base's vz) flattened the others.
    pub y_range: Option<[f64; 2]>,
}

impl PlotLook {
    /// The look of `view` (a time series view as a layout's entry).
    pub fn of(view: &ContainerLike, legend: Option<rerun::blueprint::components::Corner2D>, y_range: Option<[f64; 2]>) -> Option<Self> {
        Some(Self { view: view_path(view)?, legend, y_range })
    }

    /// A commanded-vs-achieved velocity view's look: on [`VELOCITY_Y_RANGE`] (a fall's
    /// vz no longer sets it), its legend (`with_legend`) in the bottom left, below the
    /// walk (vx forward, vy small) and over the oldest steps, not the newest the view
    /// follows on its right.
    pub fn velocity(view: &ContainerLike, with_legend: bool) -> Option<Self> {
        Self::of(view, with_legend.then_some(rerun::blueprint::components::Corner2D::LeftBottom), Some(VELOCITY_Y_RANGE))
    }
}

/// The events (contacts, fallbacks, falls) as a text log, and its path for
/// [`Layout::text_logs`] (its columns: level and text).
pub fn events_view() -> (ContainerLike, Vec<rerun::EntityPath>) {
    let events: ContainerLike = TextLogView::new("Events").with_origin(paths::INFO).into();
    let text_logs = view_path(&events).into_iter().collect();
    (events, text_logs)
}

/// A view's blueprint path (none for a container).
pub fn view_path(view: &ContainerLike) -> Option<rerun::EntityPath> {
    match view {
        ContainerLike::View(v) => Some(v.blueprint_path()),
        _ => None,
    }
}

/// The velocity plots' y range at the start (m/s): the archive's descriptor bounds,
/// +-0.5 m/s, with room around them.
pub const VELOCITY_Y_RANGE: [f64; 2] = [-0.6, 0.6];

/// A 3-D view's camera: where it starts and the entity it then tracks.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewEye {
    /// The view's blueprint path.
    pub view: rerun::EntityPath,
    pub eye: Eye,
    /// The anchor the view follows (its robot's [`paths::view_anchor`], see [`super::follow`]).
    pub follows: String,
}

impl From<Blueprint> for Layout {
    fn from(blueprint: Blueprint) -> Self {
        Layout { blueprint, eyes: vec![], plots: vec![], text_logs: vec![] }
    }
}

/// `view` as a layout's entry, its `camera` (an eye and the entity it follows; if
/// any) noted in `eyes`.
pub fn view_with_eye(view: impl Into<ContainerLike>, camera: Option<(Eye, String)>, eyes: &mut Vec<ViewEye>) -> ContainerLike {
    let view = view.into();
    if let (Some((eye, follows)), Some(path)) = (camera, view_path(&view)) {
        eyes.push(ViewEye { view: path, eye, follows });
    }
    view
}

/// Sends `layout` to `rec` as the default blueprint, made active (as
/// `RecordingStreamBuilder::with_blueprint` does), its eyes with it.
pub fn send_layout(rec: &RecordingStream, layout: Layout) -> Result<()> {
    use rerun::blueprint::BlueprintActivation;
    use rerun::external::re_sdk_types::blueprint::archetypes::EyeControls3D;
    use rerun::log::LogMsg;
    // Logging off (`RERUN=off`): rerun's blueprint maker makes nothing and then panics.
    if !rec.is_enabled() {
        return Ok(());
    }
    let activation = BlueprintActivation { make_active: true, make_default: true };
    if layout.eyes.is_empty() && layout.plots.is_empty() && layout.text_logs.is_empty() {
        return layout.blueprint.send(rec, activation).context("cannot send the blueprint");
    }
    // The blueprint's messages as rerun makes them, caught in memory.
    let (mem, storage) = RecordingStreamBuilder::new(APP_ID).memory().context("cannot make the blueprint")?;
    layout.blueprint.send(&mem, activation).context("cannot make the blueprint")?;
    mem.flush_blocking().context("cannot make the blueprint")?;
    let mut msgs = storage.take();
    let cmd = msgs.iter().position(|m| matches!(m, LogMsg::BlueprintActivationCommand(_))).map(|i| msgs.remove(i));
    let Some(LogMsg::BlueprintActivationCommand(cmd)) = cmd else {
        anyhow::bail!("rerun made a blueprint without its activation command");
    };
    let id = cmd.blueprint_id.clone();
    // The memory stream's own recording is not the blueprint's.
    msgs.retain(|m| m.store_id() == &id);
    // The eyes (and legends), in the same blueprint store, at the time rerun logs the
    // blueprint at: re_sdk's builder sets no view property.
    let (eyes, eye_rows) = RecordingStreamBuilder::new(id.application_id().clone())
        .recording_id(id.recording_id().clone())
        .blueprint()
        .memory()
        .context("cannot make the blueprint")?;
    eyes.set_time_sequence(super::paths::BLUEPRINT_TIME, 0);
    for v in &layout.eyes {
        let controls = EyeControls3D::new().with_position(v.eye.position).with_look_target(v.eye.target).with_tracking_entity(v.follows.as_str());
        eyes.log(format!("{}/EyeControls3D", v.view), &controls)?;
    }
    for view in &layout.text_logs {
        use rerun::external::re_sdk_types::blueprint::{archetypes::TextLogColumns, datatypes::{TextLogColumn, TextLogColumnKind}};
        let column = |kind, visible: bool| TextLogColumn { kind, visible: visible.into() };
        let columns = [column(TextLogColumnKind::EntityPath, false), column(TextLogColumnKind::LogLevel, true), column(TextLogColumnKind::Body, true)];
        eyes.log(format!("{view}/TextLogColumns"), &TextLogColumns::new().with_text_log_columns(columns))?;
    }
    for p in &layout.plots {
        use rerun::external::re_sdk_types::blueprint::archetypes::{PlotLegend, ScalarAxis};
        let legend = PlotLegend::new().with_visible(p.legend.is_some());
        let legend = match p.legend {
            Some(corner) => legend.with_corner(corner),
            None => legend,
        };
        eyes.log(format!("{}/PlotLegend", p.view), &legend)?;
        if let Some(range) = p.y_range {
            eyes.log(format!("{}/ScalarAxis", p.view), &ScalarAxis::new().with_range(range).with_zoom_lock(false))?;
        }
    }
    eyes.flush_blocking().context("cannot make the blueprint")?;
    msgs.extend(eye_rows.take().into_iter().filter(|m| matches!(m, LogMsg::ArrowMsg(..))));
    rec.send_blueprint(msgs, cmd);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::lab;
    use super::*;

    /// Each 3-D view's eye, and the anchor it follows, is a row of the blueprint's own
    /// store, at the view's path, before the command that makes the blueprint active.
    #[test]
    fn a_layouts_eyes_go_into_its_blueprint_store_before_it_is_activated() {
        use rerun::external::re_sdk_types::blueprint::archetypes::EyeControls3D;
        use rerun::log::{Chunk, LogMsg};
        let eye = Eye { position: [1.0, -2.0, 3.0], target: [0.5, 0.0, 0.4] };
        let names = ["g1".to_string(), paths::second_robot("g1")];
        let layout = lab::blueprint(&names, Some(eye));
        let views: Vec<String> = layout.eyes.iter().map(|v| v.view.to_string()).collect();
        assert_eq!(views.len(), 2, "one eye per robot's view");
        // The latent and PoE plots draw no legend, the velocity plot's is in the bottom
        // left; velocity and PoE start on a set y range.
        let looks: Vec<(String, Option<u8>, Option<[f64; 2]>)> = layout.plots.iter().map(|p| (p.view.to_string(), p.legend.map(|c| c as u8), p.y_range)).collect();
        // Two robots: no velocity legend either (10 entries covered the plot).
        assert_eq!(looks.iter().map(|(_, l, y)| (*l, *y)).collect::<Vec<_>>(), [(None, None), (None, Some(VELOCITY_Y_RANGE)), (None, Some([-0.05, 1.05]))]);
        let one = lab::blueprint(&names[..1], Some(eye));
        assert_eq!(one.plots.iter().map(|p| p.legend.map(|c| c as u8)).collect::<Vec<_>>(), [None, Some(3), None], "one robot's velocity legend, bottom left");
        let (mut legends, mut ranges) = (vec![], vec![]);
        let follows: Vec<String> = layout.eyes.iter().map(|v| v.follows.clone()).collect();
        let (rec, storage) = RecordingStreamBuilder::new(APP_ID).memory().unwrap();
        send_layout(&rec, layout).unwrap();
        rec.flush_blocking().unwrap();
        let msgs = storage.take();
        let last = msgs.iter().rposition(|m| matches!(m, LogMsg::BlueprintActivationCommand(_))).expect("an activation command");
        let LogMsg::BlueprintActivationCommand(cmd) = &msgs[last] else { unreachable!() };
        let (mut eyes, mut blueprint_views) = (vec![], vec![]);
        for (i, m) in msgs.iter().enumerate() {
            let LogMsg::ArrowMsg(store, arrow) = m else { continue };
            if store != &cmd.blueprint_id {
                continue;
            }
            assert!(i < last, "a blueprint row after the activation");
            let chunk = Chunk::from_arrow_msg(arrow).unwrap();
            let path = chunk.entity_path().to_string();
            if let Some(view) = path.strip_suffix("/EyeControls3D") {
                let at: Vec<[f32; 3]> = chunk.iter_slices::<[f32; 3]>(EyeControls3D::descriptor_position().component).flat_map(|r| r.to_vec()).collect();
                let looks: Vec<[f32; 3]> = chunk.iter_slices::<[f32; 3]>(EyeControls3D::descriptor_look_target().component).flat_map(|r| r.to_vec()).collect();
                let tracks: Vec<String> = chunk.iter_slices::<String>(EyeControls3D::descriptor_tracking_entity().component).flat_map(|r| r.into_iter().map(|s| s.to_string())).collect();
                eyes.push((view.to_string(), at, looks, tracks));
            } else if let Some(view) = path.strip_suffix("/PlotLegend") {
                use rerun::external::re_sdk_types::blueprint::archetypes::PlotLegend;
                let visible: Vec<bool> = chunk.iter_slices::<bool>(PlotLegend::descriptor_visible().component).flat_map(|r| r.iter().collect::<Vec<bool>>()).collect();
                let corner: Vec<u8> = chunk.iter_slices::<u8>(PlotLegend::descriptor_corner().component).flat_map(|r| r.to_vec()).collect();
                legends.push((view.to_string(), visible, corner));
            } else if let Some(view) = path.strip_suffix("/ScalarAxis") {
                use rerun::external::re_sdk_types::blueprint::archetypes::ScalarAxis;
                let range: Vec<[f64; 2]> = chunk.iter_slices::<[f64; 2]>(ScalarAxis::descriptor_range().component).flat_map(|r| r.to_vec()).collect();
                ranges.push((view.to_string(), range));
            } else if views.contains(&path) {
                blueprint_views.push(path);
            }
        }
        eyes.sort_by(|a, b| a.0.cmp(&b.0));
        let mut want: Vec<_> = views.iter().zip(&follows).map(|(v, f)| (v.clone(), vec![eye.position], vec![eye.target], vec![f.clone()])).collect();
        want.sort_by(|a, b| a.0.cmp(&b.0));
        assert_eq!(eyes, want);
        // Each view follows its own robot's anchor.
        let mut want_follows: Vec<String> = names.iter().map(|n| paths::view_anchor(n)).collect();
        let mut follows = follows;
        follows.sort();
        want_follows.sort();
        assert_eq!(follows, want_follows);
        blueprint_views.sort();
        blueprint_views.dedup();
        assert_eq!(blueprint_views.len(), 2, "the eyes' views are the blueprint's: {views:?}");
        legends.sort();
        ranges.sort_by(|a, b| a.0.cmp(&b.0));
        let mut want_legends: Vec<_> = looks.iter().map(|(v, l, _)| (v.clone(), vec![l.is_some()], l.iter().copied().collect::<Vec<u8>>())).collect();
        want_legends.sort();
        assert_eq!(legends, want_legends, "each plot's legend, as its look says");
        let mut want_ranges: Vec<_> = looks.iter().filter_map(|(v, _, y)| Some((v.clone(), vec![(*y)?]))).collect();
        want_ranges.sort_by(|a, b| a.0.cmp(&b.0));
        assert_eq!(ranges, want_ranges, "the y ranges set");
    }
}
