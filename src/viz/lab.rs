//! The lab's default layout: each robot in its own 3-D view of the same scene (side
//! by side, as in Fig. 1 of the supplement), events below; velocity profiles (with
//! the base velocity, height and joints in tabs beside them), the latent z, the
//! latent map and the PoE split on the right; the session timeline.

use rerun::blueprint::components::PanelState;
use rerun::blueprint::{Blueprint, BlueprintPanel, Horizontal, SelectionPanel, Spatial2DView, Spatial3DView, Tabs, TimePanel, TimeSeriesView, Vertical};

use super::{paths, view_with_eye, Eye, Layout, PlotLook};

/// The layout for robots `names` (the first robot, then the second if there is one),
/// each 3-D view's camera starting at `eye` (the task's; else the viewer's choice) and
/// following its robot's view anchor ([`super::follow`]).
pub fn blueprint(names: &[String], eye: Option<Eye>) -> Layout {
    layout(names, eye, paths::LAB_STEP, true)
}

/// The lab's layout for a fused rollout's recording (`dldl record --checkpoint`): one
/// robot, on the recording's `sim_time` timeline, the viewer's panels as it keeps them.
pub fn recording(name: &str, eye: Option<Eye>) -> Layout {
    layout(&[name.to_string()], eye, paths::SIM_TIME, false)
}

/// [`blueprint`]'s views, the time panel on `timeline`; `folded`: the viewer's own
/// panels start folded (in the lab, whose panel is the control surface).
fn layout(names: &[String], eye: Option<Eye>, timeline: &str, folded: bool) -> Layout {
    let mut views = vec![];
    let mut eyes = vec![];
    for (i, name) in names.iter().enumerate() {
        // Each view shows the scene and its own robot, not the other.
        let mut contents = vec![format!("+ /{}/**", paths::WORLD)];
        for other in names.iter().filter(|o| *o != name) {
            contents.extend(paths::robot_entities(other).iter().map(|e| format!("- /{e}")));
        }
        let title = format!("Robot {} ({name})", if i == 0 { "A" } else { "B" });
        views.push(view_with_eye(Spatial3DView::new(title).with_origin(paths::WORLD).with_contents(contents), eye.map(|e| (e, paths::view_anchor(name))), &mut eyes));
    }
    // 16 (or 32) latent series: the legend would cover the plot; hovering names a line.
    let latent: rerun::blueprint::ContainerLike = TimeSeriesView::new("Latent z (a line per dimension; hover for its name)").with_origin(paths::LATENT_PLOTS).into();
    // Two robots' 10 legend entries covered most of the plot: none then (hovering names
    // a line; B's are A's colours, darker).
    let velocity: rerun::blueprint::ContainerLike = TimeSeriesView::new("Velocity (heading frame)").with_origin(paths::VELOCITY_PLOTS).into();
    // Two shares near 1 and near 0 in a short view: any corner's legend covers one;
    // the title says which is which, short enough for the column at 1280 wide.
    let poe: rerun::blueprint::ContainerLike = TimeSeriesView::new("Phi's share (robot colour), fallback (red)").with_origin(paths::POE_PLOTS).into();
    let (events, text_logs) = super::events_view();
    let plots = [PlotLook::of(&latent, None, None), PlotLook::velocity(&velocity, names.len() == 1), PlotLook::of(&poe, None, Some([-0.05, 1.05]))].into_iter().flatten().collect();
    let blueprint = Blueprint::new(Horizontal::new([
        Vertical::new([Horizontal::new(views).into(), events]).with_row_shares([5.0, 1.0]).into(),
        Vertical::new([
            // The body's plots behind the velocity's tab: logged every step, shown on a
            // click (a hidden tab costs the renderer nothing).
            // Short titles: four tabs share the column.
            Tabs::new([
                velocity,
                TimeSeriesView::new("Base velocity").with_origin(paths::BASE_PLOTS).into(),
                TimeSeriesView::new("Height").with_origin(paths::HEIGHT_PLOTS).into(),
                TimeSeriesView::new("Joints").with_origin(paths::JOINT_PLOTS).into(),
            ])
            .into(),
            latent,
            Spatial2DView::new("Latent map (library, principal directions)").with_origin(paths::LATENT_MAP).into(),
            poe,
        ])
        // The velocity's the tallest: at 2 of 7 of 1000 px its axis had one tick (0)
        // and its legend covered a third of it.
        .with_row_shares([3.0, 1.5, 2.0, 1.0])
        .into(),
    ])
    .with_column_shares([3.0, 2.0]));
    // The lab's panel is the control surface: the viewer's own side panels start folded,
    // and the time panel shows its bar (play, the timeline) without the stream tree.
    let blueprint = if folded {
        blueprint
            .with_time_panel(TimePanel::new().with_timeline(timeline).with_state(PanelState::Collapsed))
            .with_blueprint_panel(BlueprintPanel::new().with_state(PanelState::Collapsed))
            .with_selection_panel(SelectionPanel::new().with_state(PanelState::Collapsed))
    } else {
        blueprint.with_time_panel(TimePanel::new().with_timeline(timeline))
    };
    Layout { blueprint, eyes, plots, text_logs }
}
