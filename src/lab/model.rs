//! A checkpoint made ready to act: its policy, latent library and latent map.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result};

use super::controls::LatentChoice;
use crate::eval::evaluate::{draw_latent, Latents};
use crate::learn::act::Policy;
use crate::learn::encode::LatentLibrary;
use crate::learn::latent_map::LatentMap;
use crate::learn::Checkpoint;

pub struct Model {
    pub path: PathBuf,
    pub robot: String,
    pub task: String,
    pub policy: Arc<Policy>,
    /// `NAME.latents.json` beside the checkpoint, when `dldl encode` made one.
    pub library: Option<LatentLibrary>,
    /// Why the library beside the checkpoint cannot be used (another robot's, another
    /// policy's, damaged): the model still acts with random latents, and a library or
    /// manual latent asked for says this.
    pub library_error: Option<String>,
    pub map: Option<Arc<LatentMap>>,
    /// The physics its training data was simulated with, when the checkpoint says.
    pub physics: Option<crate::data::Physics>,
    /// An exported model (`dldl export`): it cannot be encoded with.
    pub acting_only: bool,
    /// Why its policy is as initialised (a run stopped within T_init), if it is.
    pub untrained: Option<String>,
}

impl Model {
    pub fn load(path: &Path) -> Result<Self> {
        let ck = Checkpoint::read(path)?;
        let untrained = ck.untrained(path).map(|why| format!("{why}: it acts as initialised"));
        if let Some(why) = &untrained {
            log::warn!("{why}");
        }
        let policy = Arc::new(Policy::from_checkpoint(&ck).with_context(|| format!("checkpoint {}", path.display()))?);
        let lib_path = crate::eval::sweep::library_path(path);
        let (library, library_error) = match lib_path.exists().then(|| LatentLibrary::load_for(&lib_path, path, &ck)) {
            None => (None, None),
            Some(Ok(l)) => (Some(l), None),
            Some(Err(e)) => {
                log::warn!("{e:#} (random latents still work)");
                (None, Some(format!("{e:#}")))
            }
        };
        let map = library.as_ref().filter(|l| !l.episodes.is_empty()).map(LatentMap::of).transpose()?.map(Arc::new);
        Ok(Self { path: path.to_path_buf(), robot: ck.layout.robot.clone(), task: ck.layout.task.clone(), policy, library, library_error, map, physics: ck.layout.physics, acting_only: ck.acting_only, untrained })
    }

    /// A warning (logged) when `params` simulate `robot` with other physics than the
    /// model's data had: it acts in dynamics it never saw. Its text, if any.
    pub fn warn_if_physics_differs(&self, robot: &crate::robot::Robot, params: &crate::sim::SimParams) -> Option<String> {
        let now = crate::data::collect::physics(robot, params);
        let differs = now.differs_from(self.physics).map(|d| format!("{}: {d}", self.path.display()));
        if let Some(d) = &differs {
            log::warn!("{d}");
        }
        differs
    }

    /// A latent asked for by name (`--latent`) that the model cannot take: any but a
    /// random one for an AWAC model (the panel's choice is simply ignored by it).
    pub fn check_asked(&self, choice: &LatentChoice) -> Result<()> {
        if self.policy.latent_free && !matches!(choice, LatentChoice::Random(_)) {
            anyhow::bail!("{} is an AWAC (latent-free) model: it takes no latent, so library and manual latents mean nothing to it", self.path.display());
        }
        Ok(())
    }

    /// The latent `choice` stands for (zeros for an AWAC model, which ignores it).
    pub fn latent(&self, choice: &LatentChoice) -> Result<Vec<f32>> {
        let lib_path = || crate::eval::sweep::library_path(&self.path);
        if self.policy.latent_free {
            return Ok(vec![0.0; self.policy.latent_dim]);
        }
        if let (Some(e), LatentChoice::Library(_) | LatentChoice::Manual(_)) = (&self.library_error, choice) {
            anyhow::bail!("{e}");
        }
        Ok(match choice {
            LatentChoice::Random(seed) => draw_latent(&Latents::Random, self.policy.latent_dim, *seed)?.0,
            LatentChoice::Library(k) => {
                let how = crate::learn::encode::how_to_encode(&self.path, self.acting_only);
                let lib = self.library.as_ref().with_context(|| format!("no latent library {} ({how})", lib_path().display()))?;
                let e = lib.episodes.get(*k).with_context(|| format!("latent {k}: the library {} has {} entries", lib_path().display(), lib.episodes.len()))?;
                e.latent.clone()
            }
            LatentChoice::Manual(coeffs) => {
                let map = self.map.as_ref().with_context(|| format!("manual latents need a latent library ({})", lib_path().display()))?;
                map.compose(coeffs)
            }
        })
    }

    /// One line for the panel.
    pub fn describe(&self) -> String {
        let lib = match &self.library {
            Some(l) => {
                let outside = |f: &Option<crate::learn::encode::LatentFit>| f.as_ref().and_then(|f| f.outside_limits).map(|o| format!("{:.0} %", 100.0 * o));
                let limits = match (outside(&l.library_fit), outside(&l.random_fit)) {
                    // Where pi's mean leaves the joint limits the loop falls back to Phi.
                    (Some(lib), Some(rand)) => format!("; on the data pi leaves the joint limits on {lib} of states with library latents, {rand} with random ones"),
                    _ => String::new(),
                };
                format!("{} library latents (policy fit: mean |mu_pi - a| {:.3} action units on its data, each transition given its own posterior latent{limits})", l.episodes.len(), l.policy_fit)
            }
            None => match &self.library_error {
                Some(e) => format!("latent library unusable ({e})"),
                None => "no latent library".into(),
            },
        };
        let kind = if self.policy.latent_free { "AWAC (latent-free)" } else { "DLDL" };
        format!("{} ({kind}, {} {}), {lib}", self.path.display(), self.robot, self.task)
    }
}
