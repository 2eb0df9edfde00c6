//! The latent library's principal directions: a 2-D map of the library (the lab's
//! latent map) and coordinates for composing a latent by hand (the lab's sliders).

use anyhow::{ensure, Result};
use nalgebra::{DMatrix, SymmetricEigen};

use super::encode::{EpisodeLatent, LatentLibrary};

#[derive(Clone, Debug)]
pub struct LatentMap {
    pub mean: Vec<f32>,
    /// Unit principal directions, by decreasing variance.
    pub axes: Vec<Vec<f32>>,
    /// The library's standard deviation along each axis.
    pub scales: Vec<f32>,
    /// Each library entry on the first two axes.
    pub points: Vec<[f32; 2]>,
    /// Each entry's label: its episode and the gait style it was collected with.
    pub labels: Vec<String>,
}

impl LatentMap {
    pub fn of(lib: &LatentLibrary) -> Result<Self> {
        let (n, d) = (lib.episodes.len(), lib.latent_dim);
        ensure!(n > 0 && d > 0, "the latent library {} is empty", lib.checkpoint);
        ensure!(lib.episodes.iter().all(|e| e.latent.len() == d), "the latent library {} mixes latent sizes", lib.checkpoint);
        let mean: Vec<f64> = (0..d).map(|k| lib.episodes.iter().map(|e| e.latent[k] as f64).sum::<f64>() / n as f64).collect();
        let centred = DMatrix::from_fn(n, d, |i, k| lib.episodes[i].latent[k] as f64 - mean[k]);
        let cov = centred.transpose() * &centred / n.max(2).saturating_sub(1) as f64;
        let eig = SymmetricEigen::new(cov);
        let mut order: Vec<usize> = (0..d).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let mut axes = vec![];
        let mut scales = vec![];
        for &k in &order {
            let mut v: Vec<f32> = eig.eigenvectors.column(k).iter().map(|&x| x as f32).collect();
            // A fixed sign: the largest component positive.
            let big = v.iter().copied().fold(0f32, |m, x| if x.abs() > m.abs() { x } else { m });
            if big < 0.0 {
                v.iter_mut().for_each(|x| *x = -*x);
            }
            axes.push(v);
            scales.push(eig.eigenvalues[k].max(0.0).sqrt() as f32);
        }
        let mut map = Self { mean: mean.iter().map(|&m| m as f32).collect(), axes, scales, points: vec![], labels: vec![] };
        map.points = lib.episodes.iter().map(|e| map.project(&e.latent)).collect();
        map.labels = lib.episodes.iter().map(style_label).collect();
        Ok(map)
    }

    /// `z` on the first two principal axes.
    pub fn project(&self, z: &[f32]) -> [f32; 2] {
        let coord = |a: usize| self.axes.get(a).map_or(0.0, |ax| ax.iter().zip(z).zip(&self.mean).map(|((v, z), m)| v * (z - m)).sum());
        [coord(0), coord(1)]
    }

    /// The library's points' bounding box on the map, `[min, max]` (none: no finite point).
    pub fn extent(&self) -> Option<[[f32; 2]; 2]> {
        self.central_extent(0.0)
    }

    /// The box that leaves out the `ceil(q n)` lowest and highest of the `n` points along
    /// each axis (at most all but the middle one; `q` 0: the bounding box), `[min, max]`
    /// (none: no finite point). Rounded up, so that a small library's one far outlier
    /// is left out too.
    pub fn central_extent(&self, q: f32) -> Option<[[f32; 2]; 2]> {
        let finite: Vec<&[f32; 2]> = self.points.iter().filter(|p| p.iter().all(|v| v.is_finite())).collect();
        let n = finite.len();
        if n == 0 {
            return None;
        }
        let (mut lo, mut hi) = ([0f32; 2], [0f32; 2]);
        for k in 0..2 {
            let mut v: Vec<f32> = finite.iter().map(|p| p[k]).collect();
            v.sort_by(f32::total_cmp);
            let at = ((q.clamp(0.0, 0.5) * n as f32).ceil() as usize).min((n - 1) / 2);
            (lo[k], hi[k]) = (v[at], v[n - 1 - at]);
        }
        Some([lo, hi])
    }

    /// Half the room the lab's map leaves around a robot's point (its marker and label)
    /// along each axis: 4 % of the library's extent along it (a flat library gets a
    /// flat margin; the view's letterboxing leaves the rest), 1 with none.
    pub fn margin(&self) -> [f32; 2] {
        let extent = self.extent();
        [0, 1].map(|k| {
            let e = extent.map_or(0.0, |[lo, hi]| hi[k] - lo[k]);
            if e.is_finite() && e > 0.0 { 0.04 * e } else { 1.0 }
        })
    }

    /// The latent at `coeffs` library standard deviations along the first axes
    /// (missing coefficients are 0: the library mean).
    pub fn compose(&self, coeffs: &[f32]) -> Vec<f32> {
        let mut z = self.mean.clone();
        for ((c, ax), s) in coeffs.iter().zip(&self.axes).zip(&self.scales) {
            for (zk, v) in z.iter_mut().zip(ax) {
                *zk += c * s * v;
            }
        }
        z
    }
}

/// `ep 12: len 0.18 h 0.70 ...` from an entry's gait style (the keys it has).
pub fn style_label(e: &EpisodeLatent) -> String {
    let short = [("step_length", "len"), ("body_height", "h"), ("lateral_speed", "lat"), ("turn_rate", "turn"), ("step_duration", "T"), ("arm_swing", "arm")];
    let parts: Vec<String> = short.iter().filter_map(|(k, s)| e.style.get(*k).map(|v| format!("{s} {v:.2}"))).collect();
    format!("ep {}: {}", e.episode, parts.join(" "))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(episode: u32, latent: Vec<f32>) -> EpisodeLatent {
        let style = [("body_height".to_string(), 0.7), ("step_length".to_string(), 0.18)].into_iter().collect();
        EpisodeLatent { episode, task: "open".into(), seed: 0, steps: 10, termination: "time".into(), style, latent, latent_std: vec![0.1; 3] }
    }

    #[test]
    fn the_map_finds_the_library_spread_and_composes_back() {
        // Spread 2 along (1,1,0)/sqrt2, 0.5 along z, none along (1,-1,0).
        let r = std::f32::consts::FRAC_1_SQRT_2;
        let pts = [(2.0, 0.5), (-2.0, 0.5), (2.0, -0.5), (-2.0, -0.5)];
        let episodes = pts.iter().enumerate().map(|(i, &(a, b))| entry(i as u32, vec![1.0 + a * r, a * r, b])).collect();
        let lib = LatentLibrary { checkpoint: "c".into(), dataset: "d".into(), robot: "g1".into(), latent_dim: 3, policy_fit: 0.0, library_fit: None, random_fit: None, data_at_limits: None, policy_id: None, episodes };
        let map = LatentMap::of(&lib).unwrap();
        assert_eq!(map.mean, vec![1.0, 0.0, 0.0]);
        assert!((map.axes[0][0] - r).abs() < 1e-5 && (map.axes[0][1] - r).abs() < 1e-5, "{:?}", map.axes[0]);
        assert!((map.axes[1][2] - 1.0).abs() < 1e-5, "{:?}", map.axes[1]);
        // Sample std with n - 1: sqrt(4 * 4 / 3) and sqrt(4 * 0.25 / 3).
        assert!((map.scales[0] - (16.0f32 / 3.0).sqrt()).abs() < 1e-4 && (map.scales[1] - (1.0f32 / 3.0).sqrt()).abs() < 1e-4);
        assert!(map.scales[2] < 1e-3);
        assert!((map.points[0][0] - 2.0).abs() < 1e-5 && (map.points[0][1] - 0.5).abs() < 1e-5, "{:?}", map.points[0]);
        let z = map.compose(&[0.5, -1.0]);
        let p = map.project(&z);
        assert!((p[0] - 0.5 * map.scales[0]).abs() < 1e-5 && (p[1] + map.scales[1]).abs() < 1e-5);
        assert_eq!(map.compose(&[]), map.mean);
        assert_eq!(map.labels[1], "ep 1: len 0.18 h 0.70");
        // Library points 4 across on the first axis, 1 on the second.
        let m = map.margin();
        assert!((m[0] - 0.16).abs() < 1e-5 && (m[1] - 0.04).abs() < 1e-5, "{m:?}");
        let [lo, hi] = map.extent().unwrap();
        assert!([lo[0] + 2.0, lo[1] + 0.5, hi[0] - 2.0, hi[1] - 0.5].iter().all(|d| d.abs() < 1e-5), "{lo:?}..{hi:?}");
    }

    #[test]
    fn the_central_extent_leaves_out_a_share_rounded_up_and_never_the_middle() {
        let map = |points: Vec<[f32; 2]>| LatentMap { mean: vec![], axes: vec![], scales: vec![], points, labels: vec![] };
        let m = map(vec![[3.0, 0.0], [100.0, 0.0], [0.0, 0.0], [f32::NAN, 7.0], [1.0, 0.0], [2.0, -5.0]]);
        // Five finite points: 2 % of them rounds up to one at each end (a small
        // library's far outlier is left out); the non-finite one is not a point.
        assert_eq!(m.central_extent(0.02), Some([[1.0, 0.0], [3.0, 0.0]]));
        assert_eq!(m.extent(), Some([[0.0, -5.0], [100.0, 0.0]]));
        // Half or more: the middle point alone.
        assert_eq!(m.central_extent(0.9), Some([[2.0, 0.0], [2.0, 0.0]]));
        // One or two points: all kept.
        assert_eq!(map(vec![[1.0, 2.0]]).central_extent(0.4), Some([[1.0, 2.0], [1.0, 2.0]]));
        assert_eq!(map(vec![[1.0, 2.0], [3.0, 0.0]]).central_extent(0.4), Some([[1.0, 0.0], [3.0, 2.0]]));
        assert_eq!(map(vec![[f32::INFINITY, 0.0]]).central_extent(0.02), None);
    }

    #[test]
    fn an_empty_library_is_an_error() {
        let lib = LatentLibrary { checkpoint: "c.safetensors".into(), dataset: "d".into(), robot: "g1".into(), latent_dim: 3, policy_fit: 0.0, library_fit: None, random_fit: None, data_at_limits: None, policy_id: None, episodes: vec![] };
        assert!(LatentMap::of(&lib).unwrap_err().to_string().contains("empty"));
    }
}
