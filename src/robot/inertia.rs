//! Mass-property algebra: merging fixed links, flooring singular tensors,
//! and the uniform box with the same inertia (a proxy shape for a missing mesh).

use nalgebra::{Isometry3, Matrix3, Point3, SymmetricEigen, Vector3};

use super::model::Inertial;

/// Smallest principal moment we let through (kg·m²). Some official links ship a
/// singular tensor, which the solver's mass-matrix factorisation can't take.
pub const MIN_PRINCIPAL_INERTIA: f64 = 1e-6;

/// `b` expressed in the frame of `a` through `pose_b_in_a`, then summed with `a`.
pub fn combine(a: &Inertial, b: &Inertial, pose_b_in_a: &Isometry3<f64>) -> Inertial {
    let m = a.mass + b.mass;
    if m <= 0.0 {
        return Inertial::zero();
    }
    let rot = pose_b_in_a.rotation.to_rotation_matrix();
    let com_b = (pose_b_in_a * Point3::from(b.com)).coords;
    let com = (a.mass * a.com + b.mass * com_b) / m;
    let shift = |mass: f64, d: Vector3<f64>| mass * (Matrix3::identity() * d.dot(&d) - d * d.transpose());
    let inertia = a.inertia
        + shift(a.mass, a.com - com)
        + rot.matrix() * b.inertia * rot.matrix().transpose()
        + shift(b.mass, com_b - com);
    Inertial { mass: m, com, inertia }
}

/// Symmetrise and floor the principal moments; returns whether anything was floored.
pub fn floor_principal(inertia: &Matrix3<f64>) -> (Matrix3<f64>, bool) {
    let sym = (inertia + inertia.transpose()) * 0.5;
    let eig = SymmetricEigen::new(sym);
    let mut floored = false;
    let vals = eig.eigenvalues.map(|v| {
        if v < MIN_PRINCIPAL_INERTIA {
            floored = true;
            MIN_PRINCIPAL_INERTIA
        } else {
            v
        }
    });
    let out = eig.eigenvectors * Matrix3::from_diagonal(&vals) * eig.eigenvectors.transpose();
    (out, floored)
}

/// Principal moments and axes (columns) of a tensor, moments ascending.
pub fn principal(inertia: &Matrix3<f64>) -> (Vector3<f64>, Matrix3<f64>) {
    let eig = SymmetricEigen::new((inertia + inertia.transpose()) * 0.5);
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let vals = Vector3::new(eig.eigenvalues[idx[0]], eig.eigenvalues[idx[1]], eig.eigenvalues[idx[2]]);
    let mut axes = Matrix3::from_columns(&[
        eig.eigenvectors.column(idx[0]).into_owned(),
        eig.eigenvectors.column(idx[1]).into_owned(),
        eig.eigenvectors.column(idx[2]).into_owned(),
    ]);
    if axes.determinant() < 0.0 {
        axes.set_column(2, &(-axes.column(2)));
    }
    (vals, axes)
}

/// Full edge lengths, along the principal axes, of the uniform box with the same mass and
/// principal moments (I_x = m/12 (b² + c²) and so on), each at least `min_edge`.
pub fn equivalent_box(mass: f64, moments: &Vector3<f64>, min_edge: f64) -> Vector3<f64> {
    if mass <= 0.0 {
        return Vector3::repeat(min_edge);
    }
    let (a, b, c) = (moments.x, moments.y, moments.z);
    let edge = |s: f64| (6.0 / mass * s).max(0.0).sqrt().max(min_edge);
    Vector3::new(edge(b + c - a), edge(a + c - b), edge(a + b - c))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn combining_two_point_masses_gives_the_parallel_axis_result() {
        let p = Inertial { mass: 1.0, com: Vector3::zeros(), inertia: Matrix3::zeros() };
        let pose = Isometry3::from_parts(Translation3::new(2.0, 0.0, 0.0), UnitQuaternion::identity());
        let c = combine(&p, &p, &pose);
        assert_eq!(c.mass, 2.0);
        assert!((c.com - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-12);
        // Two 1 kg points 1 m either side of the COM: Iyy = Izz = 2, Ixx = 0.
        assert!((c.inertia - Matrix3::from_diagonal(&Vector3::new(0.0, 2.0, 2.0))).norm() < 1e-12);
    }

    #[test]
    fn equivalent_box_recovers_a_box() {
        let (m, x, y, z) = (3.0, 0.4, 0.2, 0.1);
        let moments = Vector3::new(m / 12.0 * (y * y + z * z), m / 12.0 * (x * x + z * z), m / 12.0 * (x * x + y * y));
        let e = equivalent_box(m, &moments, 0.0);
        assert!((e - Vector3::new(x, y, z)).norm() < 1e-9, "{e}");
    }

    #[test]
    fn flooring_fixes_a_singular_tensor() {
        let (t, floored) = floor_principal(&Matrix3::from_diagonal(&Vector3::new(1e-3, 0.0, 1e-3)));
        assert!(floored);
        assert!(t[(1, 1)] >= MIN_PRINCIPAL_INERTIA * 0.999);
    }
}
