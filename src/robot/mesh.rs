//! STL meshes named by a URDF: located relative to the URDF and reduced to the
//! vertex cloud whose convex hull serves as the collision proxy.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use nalgebra::Point3;

/// Resolves a URDF mesh filename (`package://pkg/x.STL`, `file://...`, or relative).
pub fn resolve(urdf_dir: &Path, filename: &str) -> PathBuf {
    if let Some(rest) = filename.strip_prefix("file://") {
        return PathBuf::from(rest);
    }
    if let Some(rest) = filename.strip_prefix("package://") {
        // package://<pkg>/<path>: try the path below the URDF, then the URDF's own folder.
        let inner = rest.split_once('/').map(|(_, p)| p).unwrap_or(rest);
        let candidates = [urdf_dir.join(inner), urdf_dir.join(rest)];
        return candidates.iter().find(|p| p.exists()).cloned().unwrap_or_else(|| candidates[0].clone());
    }
    let p = Path::new(filename);
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        urdf_dir.join(p)
    }
}

/// The largest mesh file read (the G1's largest is 3.5 MB).
const MAX_MESH_BYTES: u64 = 256 << 20;

/// Vertices of an STL file (binary or ASCII), scaled.
pub fn load_stl_points(path: &Path, scale: [f64; 3]) -> Result<Vec<Point3<f64>>> {
    // Opened without waiting for a FIFO's writer (a hang, before the check below).
    let mut file = crate::fsutil::open_without_waiting(path).with_context(|| format!("cannot open mesh {}", path.display()))?;
    // A mesh named /dev/zero (or a FIFO) would be read without end.
    let meta = file.metadata().with_context(|| format!("cannot read mesh {}", path.display()))?;
    if !meta.is_file() {
        anyhow::bail!("mesh {} is not a regular file", path.display());
    }
    if meta.len() > MAX_MESH_BYTES {
        anyhow::bail!("mesh {} is {} bytes, more than the {} MiB a link's mesh may be", path.display(), meta.len(), MAX_MESH_BYTES >> 20);
    }
    let mesh = stl_io::read_stl(&mut file).with_context(|| format!("cannot parse STL mesh {}", path.display()))?;
    if mesh.vertices.is_empty() {
        anyhow::bail!("STL mesh {} has no vertices", path.display());
    }
    let pts: Vec<Point3<f64>> = mesh
        .vertices
        .iter()
        .map(|v| Point3::new(v.0[0] as f64 * scale[0], v.0[1] as f64 * scale[1], v.0[2] as f64 * scale[2]))
        .filter(|p| p.coords.iter().all(|c| c.is_finite()))
        .collect();
    if pts.len() < 4 {
        anyhow::bail!("STL mesh {} has fewer than 4 finite vertices", path.display());
    }
    Ok(pts)
}

/// The collision shape is the points' convex hull, which needs a volume: points on one
/// plane or line were taken, and failed when the simulation built the hull.
pub fn check_solid(path: &Path, pts: &[Point3<f64>]) -> Result<()> {
    let thickness = thinnest_spread(pts);
    if thickness.is_nan() || thickness < MIN_HULL_THICKNESS {
        anyhow::bail!("STL mesh {}: its vertices lie on one plane or line (spread {thickness:.1e} m across), so they bound no solid", path.display());
    }
    Ok(())
}

/// The least spread (m, a standard deviation) a mesh's vertices may have in their
/// thinnest direction: a micrometre, far below any link's shape.
const MIN_HULL_THICKNESS: f64 = 1e-6;

/// The standard deviation of `pts` along their thinnest direction (the covariance's
/// smallest eigenvalue's root): 0 for points on one plane.
fn thinnest_spread(pts: &[Point3<f64>]) -> f64 {
    let n = pts.len() as f64;
    let mean = pts.iter().map(|p| p.coords).sum::<nalgebra::Vector3<f64>>() / n;
    let cov = pts.iter().map(|p| (p.coords - mean) * (p.coords - mean).transpose()).sum::<nalgebra::Matrix3<f64>>() / n;
    nalgebra::SymmetricEigen::new(cov).eigenvalues.min().max(0.0).sqrt()
}
