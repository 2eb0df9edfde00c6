//! The QD archive of Sec. III-C and DESIGN.md §5: a grid over the behaviour
//! descriptor (average world-frame base velocity), each cell keeping the most
//! survival steps seen; QD score = the sum over filled cells (Eq. 35).
//! Cell indexing follows pyribs' GridArchive so scores compare with its users
//! (checked against ribs 0.12's `GridArchive.index_of` on the values in the tests).

use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

/// pyribs' GridArchive epsilon: a value exactly on a cell boundary lands in the upper cell.
pub const EPSILON: f64 = 1e-6;

/// The most cells an archive holds (16 bytes each): c = 256 in three dimensions.
pub const MAX_CELLS: usize = 1 << 24;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Archive {
    pub lower: Vec<f64>,
    pub upper: Vec<f64>,
    /// Cells per dimension.
    pub cells: usize,
    /// Best score per cell (row-major over dimensions), None where empty.
    pub scores: Vec<Option<f64>>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Added {
    /// The cell was empty.
    New,
    /// The score beat the cell's.
    Improved,
    /// The cell keeps its (greater or equal) score.
    NotAdded,
}

impl Archive {
    pub fn new(lower: Vec<f64>, upper: Vec<f64>, cells: usize) -> Result<Self> {
        if lower.len() != upper.len() || lower.is_empty() {
            bail!("archive bounds: {} lower and {} upper values", lower.len(), upper.len());
        }
        if !lower.iter().zip(&upper).all(|(l, u)| l.is_finite() && u.is_finite() && l < u) {
            bail!("archive bounds {lower:?}..{upper:?} are not intervals");
        }
        if cells == 0 {
            bail!("archive needs at least one cell per dimension");
        }
        let total = cells.checked_pow(lower.len() as u32).filter(|&t| t <= MAX_CELLS).with_context(|| format!("an archive of {cells}^{} cells is over the {MAX_CELLS} this build holds", lower.len()))?;
        Ok(Self { lower, upper, cells, scores: vec![None; total] })
    }

    /// The velocity-descriptor archive of DESIGN.md: (vx, vy, vz) in [-0.5, 0.5] m/s.
    pub fn velocity(cells: usize) -> Self {
        Self::new(vec![-0.5; 3], vec![0.5; 3], cells).expect("valid bounds")
    }

    /// Grid index per dimension: floor((c (b - l) + eps) / (u - l)), clipped into [0, c - 1].
    pub fn grid_index(&self, descriptor: &[f64]) -> Result<Vec<usize>> {
        if descriptor.len() != self.lower.len() {
            bail!("descriptor has {} dimensions, archive {}", descriptor.len(), self.lower.len());
        }
        descriptor
            .iter()
            .zip(self.lower.iter().zip(&self.upper))
            .map(|(&b, (&l, &u))| {
                if !b.is_finite() {
                    bail!("descriptor {descriptor:?} is not finite (as in pyribs, NaN and inf are errors)");
                }
                let i = ((self.cells as f64 * (b - l) + EPSILON) / (u - l)).floor();
                Ok(i.clamp(0.0, (self.cells - 1) as f64) as usize)
            })
            .collect()
    }

    fn flat(&self, index: &[usize]) -> usize {
        index.iter().fold(0, |acc, &i| acc * self.cells + i)
    }

    /// Adds one evaluation; the cell's score is replaced only when strictly greater.
    pub fn add(&mut self, descriptor: &[f64], score: f64) -> Result<Added> {
        if !score.is_finite() {
            bail!("score {score} is not finite");
        }
        let k = self.flat(&self.grid_index(descriptor)?);
        Ok(match self.scores[k] {
            None => {
                self.scores[k] = Some(score);
                Added::New
            }
            Some(s) if score > s => {
                self.scores[k] = Some(score);
                Added::Improved
            }
            Some(_) => Added::NotAdded,
        })
    }

    /// Eq. 35: the sum of the scores of filled cells.
    pub fn qd_score(&self) -> f64 {
        // Folded from +0: `sum()` of no f64s is -0.0, which the lab's panel showed as "QD -0".
        self.scores.iter().flatten().fold(0.0, |qd, s| qd + s)
    }

    pub fn filled(&self) -> usize {
        self.scores.iter().filter(|s| s.is_some()).count()
    }

    /// Filled share of all cells.
    pub fn coverage(&self) -> f64 {
        self.filled() as f64 / self.scores.len() as f64
    }

    /// Cell-wise maximum of two archives of the same grid (merging shards).
    pub fn merge(&mut self, other: &Archive) -> Result<()> {
        if (&self.lower, &self.upper, self.cells) != (&other.lower, &other.upper, other.cells) {
            bail!("cannot merge archives of different grids");
        }
        for (a, b) in self.scores.iter_mut().zip(&other.scores) {
            *a = match (*a, *b) {
                (Some(x), Some(y)) => Some(x.max(y)),
                (x, y) => x.or(y),
            };
        }
        Ok(())
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        crate::fsutil::write_atomic(path, &serde_json::to_string(self)?)
    }

    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read archive {}", path.display()))?;
        let a: Archive = serde_json::from_str(&text).with_context(|| format!("invalid archive {}", path.display()))?;
        let expected = Archive::new(a.lower.clone(), a.upper.clone(), a.cells).with_context(|| format!("invalid archive {}", path.display()))?;
        if expected.scores.len() != a.scores.len() {
            bail!("archive {}: {} cells for a {}^{} grid", path.display(), a.scores.len(), a.cells, a.lower.len());
        }
        Ok(a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn indices_follow_pyribs_with_clipping_into_the_edge_cells() {
        let a = Archive::new(vec![-0.5], vec![0.5], 10).unwrap();
        let idx = |b: f64| a.grid_index(&[b]).unwrap()[0];
        assert_eq!(idx(0.0), 5);
        assert_eq!(idx(-0.5), 0);
        assert_eq!(idx(0.5), 9, "the upper bound is clipped into the last cell");
        assert_eq!(idx(0.7), 9);
        assert_eq!(idx(-3.0), 0);
        assert_eq!(idx(-0.45), 0);
        assert_eq!(idx(0.1), 6, "a boundary value goes to the upper cell");
        // 10 (-0.4 + 0.5) is 0.9999999999999998 in f64: the epsilon puts it in cell 1.
        assert_eq!(idx(-0.4), 1, "a boundary value goes to the upper cell (epsilon)");
        assert_eq!(idx(0.0999), 5);
        assert!(a.grid_index(&[f64::INFINITY]).is_err());
        assert!(a.grid_index(&[f64::NAN]).is_err());
        assert!(a.grid_index(&[0.0, 0.0]).is_err());
    }

    #[test]
    fn cells_keep_the_strictly_greater_score_and_qd_sums_them() {
        let mut a = Archive::new(vec![-0.5, -0.5], vec![0.5, 0.5], 2).unwrap();
        assert_eq!(a.qd_score().to_bits(), 0.0f64.to_bits(), "an empty archive's QD is +0");
        assert_eq!(format!("{:.0}", a.qd_score()), "0");
        assert_eq!(a.add(&[-0.1, -0.1], 100.0).unwrap(), Added::New);
        assert_eq!(a.add(&[-0.2, -0.3], 100.0).unwrap(), Added::NotAdded, "equal is not greater");
        assert_eq!(a.add(&[-0.2, -0.3], 99.0).unwrap(), Added::NotAdded);
        assert_eq!(a.add(&[-0.4, -0.4], 150.0).unwrap(), Added::Improved);
        assert_eq!(a.add(&[0.3, -0.3], 20.0).unwrap(), Added::New);
        assert_eq!(a.qd_score(), 170.0);
        assert_eq!(a.filled(), 2);
        assert_eq!(a.coverage(), 0.5);
        assert!(a.add(&[0.0, 0.0], f64::NAN).is_err());
        assert_eq!(a.qd_score(), 170.0, "a failed add changes nothing");
    }

    #[test]
    fn merging_shards_takes_the_cell_wise_maximum() {
        let mut a = Archive::velocity(10);
        let mut b = Archive::velocity(10);
        a.add(&[0.0, 0.0, 0.0], 10.0).unwrap();
        b.add(&[0.0, 0.0, 0.0], 30.0).unwrap();
        b.add(&[0.2, 0.0, 0.0], 5.0).unwrap();
        a.merge(&b).unwrap();
        assert_eq!((a.qd_score(), a.filled()), (35.0, 2));
        assert!(a.merge(&Archive::velocity(25)).is_err());
        let dir = std::env::temp_dir().join(format!("dldl-archive-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.json");
        a.save(&p).unwrap();
        assert_eq!(Archive::load(&p).unwrap(), a);
        std::fs::write(&p, "{\"lower\":[0],\"upper\":[1],\"cells\":2,\"scores\":[null]}").unwrap();
        assert!(Archive::load(&p).unwrap_err().to_string().contains("a.json"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
