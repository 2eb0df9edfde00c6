//! A dataset's diversity as a picture: each episode's mean base velocity, in 3-D
//! (vx, vy, vz) and as vx-vy and vx-vz scatters, coloured by how the episode ended.

use std::path::Path;

use anyhow::{bail, Result};
use rerun::blueprint::{Blueprint, Horizontal, Spatial2DView, Spatial3DView, Vertical};

use super::paths;

/// One episode for the plot.
pub struct EpisodePoint {
    pub velocity: [f64; 3],
    pub termination: String,
}

fn colour(termination: &str) -> [u8; 3] {
    match termination {
        t if crate::data::messages::ran_its_length(t) => [80, 200, 120],
        "fall" => [230, 70, 60],
        "contact" => [240, 170, 40],
        _ => [160, 160, 160],
    }
}

/// Writes the velocity-spread recording to `out` (.rrd, via `.partial`).
pub fn write_velocity_plot(out: &Path, title: &str, points: &[EpisodePoint]) -> Result<()> {
    if out.extension().is_none_or(|e| e != "rrd") {
        bail!("--plot {} should end in .rrd", out.display());
    }
    let blueprint = Blueprint::new(Horizontal::new([
        Spatial3DView::new("Episode mean velocity (vx, vy, vz), m/s").with_origin(paths::DATASET_VELOCITY_3D).into(),
        Vertical::new([
            Spatial2DView::new("vx (right) vs vy (up)").with_origin(paths::DATASET_VELOCITY_XY).into(),
            Spatial2DView::new("vx (right) vs vz (up)").with_origin(paths::DATASET_VELOCITY_XZ).into(),
        ])
        .into(),
    ]));
    let file = super::FileLog::create(out, title, blueprint)?;
    let rec = &file.rec;
    let colours: Vec<[u8; 3]> = points.iter().map(|p| colour(&p.termination)).collect();
    let v: Vec<[f32; 3]> = points.iter().map(|p| p.velocity.map(|x| x as f32)).collect();
    rec.log_static(paths::DATASET_VELOCITY_3D, &rerun::Points3D::new(v.clone()).with_colors(colours.clone()).with_radii([0.008f32]))?;
    // Image-style 2-D views: y grows downwards, so vy and vz are drawn negated (up = +).
    rec.log_static(paths::DATASET_VELOCITY_XY, &rerun::Points2D::new(v.iter().map(|p| [p[0], -p[1]])).with_colors(colours.clone()).with_radii([0.008f32]))?;
    rec.log_static(paths::DATASET_VELOCITY_XZ, &rerun::Points2D::new(v.iter().map(|p| [p[0], -p[2]])).with_colors(colours).with_radii([0.008f32]))?;
    // The QD descriptor's bounds, [-0.5, 0.5] per axis, as a frame of reference.
    rec.log_static(paths::dataset_bounds(paths::DATASET_VELOCITY_3D), &rerun::Boxes3D::from_half_sizes([[0.5f32, 0.5, 0.5]]).with_colors([[90u8, 90, 90]]))?;
    for view in [paths::DATASET_VELOCITY_XY, paths::DATASET_VELOCITY_XZ] {
        rec.log_static(paths::dataset_bounds(view), &rerun::Boxes2D::from_mins_and_sizes([[-0.5f32, -0.5]], [[1.0f32, 1.0]]).with_colors([[90u8, 90, 90]]))?;
    }
    file.finish()
}
