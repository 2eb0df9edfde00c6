//! Product of Experts (Eqs. 36-38): the baseline controller Phi and the policy pi,
//! both Gaussian with diagonal covariances, fused into one Gaussian.

use anyhow::{bail, Result};

/// The fused action distribution N(mu_f, diag(var_f)).
#[derive(Clone, Debug, PartialEq)]
pub struct Fused {
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
    /// Per component, the weight of Phi's mean in mu_f (1: all Phi, 0: all pi).
    pub phi_weight: Vec<f64>,
}

/// Eqs. 36-38 with Sigma_Phi = exp(x) I and Sigma_pi = diag(var_pi):
/// Sigma_f = (Sigma_Phi^-1 + Sigma_pi^-1)^-1 (37),
/// mu_f = Sigma_f (Sigma_Phi^-1 mu_Phi + Sigma_pi^-1 mu_pi) (38).
/// Written as the weight w = var_pi / (var_pi + exp(x)) on mu_Phi, which stays exact at
/// x = ±inf (x -> -inf gives Phi, x -> +inf gives pi).
pub fn fuse(mu_phi: &[f64], x: f64, mu_pi: &[f64], var_pi: &[f64]) -> Result<Fused> {
    let n = mu_phi.len();
    if mu_pi.len() != n || var_pi.len() != n {
        bail!("PoE: {} baseline, {} policy means and {} variances", n, mu_pi.len(), var_pi.len());
    }
    if x.is_nan() {
        bail!("PoE: covariance exponent x is NaN");
    }
    let var_phi = x.exp();
    let mut fused = Fused { mean: Vec::with_capacity(n), var: Vec::with_capacity(n), phi_weight: Vec::with_capacity(n) };
    for k in 0..n {
        let (m_phi, m_pi, v_pi) = (mu_phi[k], mu_pi[k], var_pi[k]);
        if !(m_phi.is_finite() && m_pi.is_finite() && v_pi.is_finite() && v_pi > 0.0) {
            bail!("PoE: component {k} is not finite (Phi {m_phi}, pi {m_pi}, var {v_pi})");
        }
        let w = v_pi / (v_pi + var_phi);
        fused.phi_weight.push(w);
        fused.mean.push(w * m_phi + (1.0 - w) * m_pi);
        fused.var.push(1.0 / (1.0 / var_phi + 1.0 / v_pi));
    }
    Ok(fused)
}

/// Why a step fell back to Phi alone.
#[derive(Clone, Debug, PartialEq)]
pub enum Fallback {
    /// The policy produced NaN/inf or a non-positive variance.
    NonFinitePolicy,
    /// The fused action left the bounds (joint limits in action units) at these components.
    OutOfBounds(Vec<PastLimit>),
}

/// A component of an action past its bound, and by how much (action units, > 0).
#[derive(Clone, Debug, PartialEq)]
pub struct PastLimit {
    pub joint: usize,
    pub by: f64,
}

/// The fused distribution, or why Phi's mean must be executed alone instead: the
/// policy output is unusable, or the fused mean leaves `[lower, upper]` (the joint
/// limits in action units). Never passes garbage to the physics. What no fallback
/// mends (sizes that differ, a NaN x, a non-finite baseline) is the outer error.
pub fn fuse_checked(mu_phi: &[f64], x: f64, mu_pi: &[f64], var_pi: &[f64], lower: &[f64], upper: &[f64]) -> Result<Result<Fused, Fallback>> {
    let n = mu_phi.len();
    if [mu_pi.len(), var_pi.len(), lower.len(), upper.len()] != [n; 4] {
        bail!("PoE: {n} baseline means, {} policy means, {} variances, {} and {} bounds", mu_pi.len(), var_pi.len(), lower.len(), upper.len());
    }
    if let Some(k) = mu_phi.iter().position(|m| !m.is_finite()) {
        bail!("PoE: the baseline's mean is not finite at component {k} ({})", mu_phi[k]);
    }
    if x.is_nan() {
        bail!("PoE: covariance exponent x is NaN");
    }
    if !(mu_pi.iter().all(|m| m.is_finite()) && var_pi.iter().all(|v| v.is_finite() && *v > 0.0)) {
        return Ok(Err(Fallback::NonFinitePolicy));
    }
    let f = fuse(mu_phi, x, mu_pi, var_pi)?;
    Ok(within_bounds(&f.mean, lower, upper).map(|()| f))
}

/// `Ok` when every component of `a` lies in `[lower, upper]`, else the ones that don't.
pub fn within_bounds(a: &[f64], lower: &[f64], upper: &[f64]) -> Result<(), Fallback> {
    let past: Vec<PastLimit> = a
        .iter()
        .zip(lower.iter().zip(upper))
        .enumerate()
        .filter_map(|(joint, (m, (lo, hi)))| {
            let by = (lo - m).max(m - hi);
            (by > 0.0).then_some(PastLimit { joint, by })
        })
        .collect();
    if past.is_empty() {
        Ok(())
    } else {
        Err(Fallback::OutOfBounds(past))
    }
}

/// A draw from N(mu_f, diag(var_f)) (Eq. 36), with standard normal draws `eps`.
pub fn sample(f: &Fused, eps: impl IntoIterator<Item = f64>) -> Vec<f64> {
    f.mean.iter().zip(&f.var).zip(eps).map(|((m, v), e)| m + v.sqrt() * e).collect()
}

impl Fused {
    /// Mean over components of Phi's weight in mu_f.
    pub fn phi_share(&self) -> f64 {
        self.phi_weight.iter().sum::<f64>() / self.phi_weight.len().max(1) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eqs_36_to_38_by_hand() {
        // Sigma_Phi = e^0 = 1, Sigma_pi = 3: Sigma_f = 1 / (1 + 1/3) = 0.75,
        // mu_f = 0.75 (2 / 1 + 6 / 3) = 3.
        let f = fuse(&[2.0], 0.0, &[6.0], &[3.0]).unwrap();
        assert!((f.var[0] - 0.75).abs() < 1e-12);
        assert!((f.mean[0] - 3.0).abs() < 1e-12);
        assert!((f.phi_weight[0] - 0.75).abs() < 1e-12);
        // x = ln 2: Sigma_Phi = 2, Sigma_pi = 2: the average, variance 1.
        let f = fuse(&[1.0, -1.0], 2f64.ln(), &[3.0, 1.0], &[2.0, 2.0]).unwrap();
        assert!((f.mean[0] - 2.0).abs() < 1e-12 && f.mean[1].abs() < 1e-12);
        assert!((f.var[0] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn the_limits_of_x_give_each_expert_alone() {
        let (phi, pi, var) = ([0.3, -0.2], [1.0, 2.0], [0.1, 0.5]);
        let f = fuse(&phi, f64::NEG_INFINITY, &pi, &var).unwrap();
        assert_eq!(f.mean, phi.to_vec());
        assert_eq!(f.var, vec![0.0, 0.0]);
        let f = fuse(&phi, f64::INFINITY, &pi, &var).unwrap();
        assert_eq!(f.mean, pi.to_vec());
        assert_eq!(f.var, var.to_vec());
        // Far but finite: close to each.
        let f = fuse(&phi, -30.0, &pi, &var).unwrap();
        assert!(f.mean.iter().zip(&phi).all(|(a, b)| (a - b).abs() < 1e-9));
    }

    #[test]
    fn unusable_policy_outputs_fall_back_to_phi() {
        let (lo, hi) = ([-1.0; 2], [1.0; 2]);
        let checked = |phi: &[f64], x: f64, pi: &[f64], var: &[f64]| fuse_checked(phi, x, pi, var, &lo, &hi).unwrap();
        let why = checked(&[0.1, 0.2], -2.4, &[f64::NAN, 0.0], &[0.1, 0.1]).unwrap_err();
        assert_eq!(why, Fallback::NonFinitePolicy);
        let why = checked(&[0.1, 0.2], -2.4, &[0.0, 0.0], &[0.0, 0.1]).unwrap_err();
        assert_eq!(why, Fallback::NonFinitePolicy, "zero variance");
        let why = checked(&[0.1, 0.2], -2.4, &[0.0, f64::INFINITY], &[0.1, 0.1]).unwrap_err();
        assert_eq!(why, Fallback::NonFinitePolicy, "infinite mean");
        let why = checked(&[0.1, 0.2], 5.0, &[0.0, 9.0], &[0.1, 0.1]).unwrap_err();
        // x = 5: Phi's weight 0.1 / (0.1 + e^5); the mean is ~9, 8 past the bound of 1.
        let w = 0.1 / (0.1 + 5f64.exp());
        assert_eq!(why, Fallback::OutOfBounds(vec![PastLimit { joint: 1, by: w * 0.2 + (1.0 - w) * 9.0 - 1.0 }]));
        let both = within_bounds(&[-1.5, 3.0], &lo, &hi).unwrap_err();
        assert_eq!(both, Fallback::OutOfBounds(vec![PastLimit { joint: 0, by: 0.5 }, PastLimit { joint: 1, by: 2.0 }]));
        assert!(within_bounds(&[-1.0, 1.0], &lo, &hi).is_ok(), "the bounds themselves are in");
        let f = checked(&[0.1, 0.2], 0.0, &[0.1, 0.2], &[1.0, 1.0]).unwrap();
        assert_eq!(f.mean, vec![0.1, 0.2]);
        assert!((f.phi_share() - 0.5).abs() < 1e-12);
        assert!(fuse(&[0.0], f64::NAN, &[0.0], &[1.0]).is_err());
        // What a fallback would hide is an error: not the policy's fault.
        for (phi, x, pi) in [(&[0.1, 0.2][..], f64::NAN, &[0.0, 0.0][..]), (&[0.1, 0.2], f64::NAN, &[f64::NAN, 0.0]), (&[0.1, f64::NAN], -2.4, &[0.0, 0.0]), (&[0.1, 0.2], -2.4, &[0.0])] {
            let e = fuse_checked(phi, x, pi, &[0.1, 0.1], &lo, &hi).unwrap_err().to_string();
            assert!(e.starts_with("PoE:"), "{e}");
        }
    }

    #[test]
    fn samples_scale_by_the_fused_std() {
        let f = fuse(&[0.0, 1.0], 0.0, &[0.0, 1.0], &[1.0, 1.0]).unwrap();
        // var_f = 1/2 on both: one unit of noise moves sqrt(1/2).
        let a = sample(&f, [1.0, -2.0]);
        assert!((a[0] - 0.5f64.sqrt()).abs() < 1e-12 && (a[1] - (1.0 - 2.0 * 0.5f64.sqrt())).abs() < 1e-12);
    }
}
