//! Checkpoints: one safetensors file holding every network, target, Adam moment and
//! the state normaliser, with the config, the observation/action layout and the
//! step count in its metadata. Written to a temporary file and renamed.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use anyhow::{bail, ensure, Context, Result};
use burn::tensor::Device;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use super::adam::{Adam, Moments};
use super::config::TrainConfig;
use super::data::Normalizer;
use super::nets::Gaussian;
use super::params::{export, load, HostTensor};
use super::trainer::{Dims, Dldl, Networks, Optimizers, Targets};
use crate::data::store::Layout;
use crate::fsutil::{create_parent, write_atomic};

pub const FORMAT: &str = "dldl-checkpoint-1";

/// The metadata key of the tensor data's digest (files written before 2026-12-24 have
/// none and are read unchecked).
const CONTENT_KEY: &str = "content_fnv1a";

/// The largest normaliser mean or std a checkpoint may hold: the largest observation
/// training takes.
const MAX_NORM: f32 = crate::data::store::MAX_VALUE;

/// A checkpoint read back: everything needed to resume, encode or act.
#[derive(Clone, Debug)]
pub struct Checkpoint {
    pub config: TrainConfig,
    pub dims: Dims,
    pub layout: Layout,
    pub norm: Normalizer,
    pub step: usize,
    pub adam_steps: BTreeMap<String, u64>,
    pub tensors: BTreeMap<String, HostTensor>,
    /// Written by [`Checkpoint::export_acting`]: the policy and normaliser only.
    pub acting_only: bool,
    /// The metrics window a run's last step closed short of its `log_every` boundary
    /// (`metrics::Window::to_json`), saved with the run's end, or with a stop (Ctrl-C,
    /// SIGTERM) inside a window, so that a resume with more steps goes on with it and
    /// its rows are an unstopped run's.
    pub metrics_window: Option<String>,
}

/// The named Adam states and the module each belongs to.
fn adam_states(o: &Optimizers) -> [(&'static str, &Adam); 6] {
    [
        ("policy", &o.policy),
        ("q1", &o.q1),
        ("q2", &o.q2),
        ("posterior", &o.posterior),
        ("likelihood", &o.likelihood),
        ("policy_mi", &o.policy_mi),
    ]
}

fn adam_module(name: &str) -> &'static str {
    match name {
        "policy" | "policy_mi" => "policy",
        "q1" => "q1",
        "q2" => "q2",
        "posterior" => "posterior",
        _ => "likelihood",
    }
}

/// The [`CONTENT_KEY`] of a safetensors file's bytes: the [`Fnv1a`](crate::fsutil::Fnv1a)
/// of its data section, after the 8-byte header length and the header (both checked
/// by the caller).
fn data_digest(file: &[u8]) -> String {
    let n = u64::from_le_bytes(file[..8].try_into().expect("8 bytes")) as usize;
    let mut digest = crate::fsutil::Fnv1a::default();
    digest.eat(&file[8 + n..]);
    digest.hex()
}

/// `safetensors::serialize` with the header's keys in sorted order. safetensors writes its
/// metadata map in HashMap order, so the same checkpoint got different bytes on every
/// write; with the header rewritten sorted (same length: the data offsets stay, and
/// readers order tensors by offset) equal contents give equal files. The metadata's
/// [`CONTENT_KEY`] is the [`Fnv1a`](crate::fsutil::Fnv1a) of the data after the
/// header: safetensors checks the header and the sizes, not the bytes, so a flipped bit
/// in a weight had loaded as a model.
fn serialize_sorted(views: Vec<(String, TensorView)>, mut meta: HashMap<String, String>) -> Result<Vec<u8>> {
    // A placeholder of the digest's length, so the header keeps its length.
    meta.insert(CONTENT_KEY.to_string(), "0".repeat(16));
    let mut data = safetensors::serialize(views, Some(meta))?;
    let n = u64::from_le_bytes(data[..8].try_into().expect("8 bytes")) as usize;
    let mut header: BTreeMap<String, serde_json::Value> = serde_json::from_slice(&data[8..8 + n])?;
    if let Some(m) = header.remove("__metadata__") {
        let mut m: BTreeMap<String, String> = serde_json::from_value(m)?;
        m.insert(CONTENT_KEY.to_string(), data_digest(&data));
        header.insert("__metadata__".into(), serde_json::to_value(m)?);
    }
    let mut text = serde_json::to_string(&header)?;
    ensure!(text.len() <= n, "sorted safetensors header is longer ({} bytes) than the original ({n})", text.len());
    text.extend(std::iter::repeat_n(' ', n - text.len()));
    data[8..8 + n].copy_from_slice(text.as_bytes());
    Ok(data)
}

/// Writes the full training state of `dldl` to `path` (atomically).
pub fn save(dldl: &Dldl, layout: &Layout, norm: &Normalizer, path: &Path) -> Result<()> {
    save_with_window(dldl, layout, norm, path, None)
}

/// [`save`], with the metrics window the run ended inside (see
/// [`Checkpoint::metrics_window`]).
pub fn save_with_window(dldl: &Dldl, layout: &Layout, norm: &Normalizer, path: &Path, metrics_window: Option<String>) -> Result<()> {
    let mut tensors: Vec<(String, HostTensor)> = vec![];
    let nets = export(&dldl.nets);
    for (name, t) in &nets {
        tensors.push((format!("nets.{name}"), t.clone()));
    }
    for (name, t) in export(&dldl.targets) {
        tensors.push((format!("targets.{name}"), t));
    }
    let mut adam_steps = BTreeMap::new();
    for (name, adam) in adam_states(&dldl.optim) {
        adam_steps.insert(name.to_string(), adam.steps);
        let prefix = format!("{}.", adam_module(name));
        let params: Vec<&(String, HostTensor)> = nets.iter().filter(|(n, _)| n.starts_with(&prefix)).collect();
        for (i, mo) in adam.moments.iter().enumerate() {
            let (pname, p) = params.get(i).context("Adam state has more entries than its network")?;
            let local = &pname[prefix.len()..];
            for (kind, v) in [("m", &mo.m), ("v", &mo.v)] {
                tensors.push((format!("adam.{name}.{kind}.{local}"), HostTensor { shape: p.shape.clone(), values: v.clone() }));
            }
        }
    }
    let d = norm.mean.len();
    tensors.push(("norm.mean".into(), HostTensor { shape: vec![d], values: norm.mean.clone() }));
    tensors.push(("norm.std".into(), HostTensor { shape: vec![d], values: norm.std.clone() }));
    // An update can leave NaN weights (or an infinite Adam moment) behind a finite loss:
    // they must not replace the last good checkpoint, which resuming could then not read.
    if let Some((name, i)) = non_finite(tensors.iter().map(|(n, t)| (n, t))) {
        let kept = if path.exists() { format!("{} is as it was", path.display()) } else { format!("nothing written to {}", path.display()) };
        bail!("not saved at step {}: `{name}` holds a non-finite value at index {i} (the run diverged: a loss weight or learning rate too large?); {kept}", dldl.step);
    }

    let mut meta = HashMap::new();
    meta.insert("format".to_string(), FORMAT.to_string());
    meta.insert("config".to_string(), dldl.config.to_toml());
    meta.insert("layout".to_string(), serde_json::to_string(layout)?);
    meta.insert("dims".to_string(), format!("{} {} {}", dldl.dims.state, dldl.dims.action, dldl.dims.latent));
    meta.insert("step".to_string(), dldl.step.to_string());
    meta.insert("adam_steps".to_string(), serde_json::to_string(&adam_steps)?);
    if let Some(w) = metrics_window {
        meta.insert("metrics_window".to_string(), w);
    }

    let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = tensors
        .into_iter()
        .map(|(n, t)| (n, t.values.iter().flat_map(|v| v.to_le_bytes()).collect(), t.shape))
        .collect();
    let views: Vec<(String, TensorView)> = bytes
        .iter()
        .map(|(n, b, s)| Ok((n.clone(), TensorView::new(Dtype::F32, s.clone(), b)?)))
        .collect::<Result<_, safetensors::SafeTensorError>>()?;
    let data = serialize_sorted(views, meta).context("cannot serialise the checkpoint")?;
    create_parent(path)?;
    write_atomic(path, data)
}

/// The first tensor (its name) holding a NaN or infinite value, and where.
fn non_finite<'a>(tensors: impl Iterator<Item = (&'a String, &'a HostTensor)>) -> Option<(&'a String, usize)> {
    tensors.into_iter().find_map(|(n, t)| t.values.iter().position(|v| !v.is_finite()).map(|i| (n, i)))
}

impl Checkpoint {
    /// Reads and checks a checkpoint; every problem names the file.
    pub fn read(path: &Path) -> Result<Self> {
        let what = path.display();
        // `train --out` takes NAME, every reader NAME.safetensors: a missing file with
        // one beside it by that name is said so.
        let named = crate::fsutil::with_suffix(path, ".safetensors");
        let hint = if !path.exists() && named.is_file() {
            format!(" (did you mean {}?)", named.display())
        } else if let Some(there) = crate::fsutil::in_checkout(path).or_else(|| crate::fsutil::in_checkout(&named)) {
            format!(" (relative to the current folder; the checkout's is {})", there.display())
        } else {
            String::new()
        };
        let bytes = std::fs::read(path).with_context(|| format!("cannot read checkpoint {what}{hint}"))?;
        let st = SafeTensors::deserialize(&bytes).with_context(|| format!("{what}: not a safetensors file (truncated or corrupt?)"))?;
        let (_, header) = SafeTensors::read_metadata(&bytes).with_context(|| format!("{what}: bad safetensors header"))?;
        let meta = header.metadata().clone().unwrap_or_default();
        let get = |k: &str| meta.get(k).with_context(|| format!("{what}: not a DLDL checkpoint (no `{k}` in its metadata)"));
        ensure!(get("format")? == FORMAT, "{what}: checkpoint format {} is not {FORMAT}", get("format")?);
        if let Some(want) = meta.get(CONTENT_KEY) {
            // deserialize above has checked the length and the header it gives.
            let got = data_digest(&bytes);
            ensure!(got == *want, "{what}: its tensor data does not match the digest in its header ({got} against {want}): the file is corrupt (a flipped bit, a part written over); remove it, then train, copy or export it again");
        }
        let config = TrainConfig::from_toml(get("config")?, &format!("{what} (config)"))?;
        let layout: Layout = serde_json::from_str(get("layout")?).with_context(|| format!("{what}: bad layout"))?;
        layout.validate().with_context(|| format!("{what}: bad layout"))?;
        let d: Vec<usize> = get("dims")?.split(' ').map(|v| v.parse()).collect::<Result<_, _>>().with_context(|| format!("{what}: bad dims"))?;
        ensure!(d.len() == 3, "{what}: bad dims");
        let dims = Dims { state: d[0], action: d[1], latent: d[2] };
        ensure!(
            dims.state == layout.obs_names.len() && dims.action == layout.action_names.len() && dims.latent == config.latent_dim,
            "{what}: network sizes {d:?} disagree with its layout and config"
        );
        let step = get("step")?.parse().with_context(|| format!("{what}: bad step"))?;
        let adam_steps = serde_json::from_str(get("adam_steps")?).with_context(|| format!("{what}: bad adam_steps"))?;
        let acting_only = meta.get("acting_only").is_some_and(|v| v == "true");
        let mut tensors = BTreeMap::new();
        for (name, view) in st.tensors() {
            let values = match view.dtype() {
                Dtype::F32 => view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
                // Exported policies keep their weights (and, before 2026-12-18, biases) in f16.
                Dtype::F16 if acting_only => view.data().chunks_exact(2).map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32()).collect(),
                other => bail!("{what}: tensor {name} is {other:?}, expected F32"),
            };
            tensors.insert(name, HostTensor { shape: view.shape().to_vec(), values });
        }
        // A NaN weight makes every action Phi's fallback: eval would score Phi as the model.
        // (What only training and encoding read is checked there: `into_trainer`,
        // `posterior`.)
        if let Some((name, i)) = non_finite(tensors.iter().filter(|(n, _)| n.starts_with("nets.policy."))) {
            bail!("{what}: tensor `{name}` holds a non-finite value at index {i} (NaN or infinite weights: a diverged run's?)");
        }
        let norm_of = |k: &str| -> Result<Vec<f32>> {
            let t = tensors.get(k).with_context(|| format!("{what}: no `{k}` tensor"))?;
            ensure!(t.values.len() == dims.state, "{what}: `{k}` has {} values for {} state dimensions", t.values.len(), dims.state);
            Ok(t.values.clone())
        };
        let norm = Normalizer { mean: norm_of("norm.mean")?, std: norm_of("norm.std")? };
        // Dividing by a zero, negative or non-finite std gives the policy inf or NaN inputs.
        if let Some((i, s)) = norm.std.iter().enumerate().find(|(_, s)| !(s.is_finite() && **s > 0.0)) {
            bail!("{what}: `norm.std` component {i} ({}) is {s}, not a positive number", layout.obs_names.get(i).map(String::as_str).unwrap_or("?"));
        }
        if let Some(i) = norm.mean.iter().position(|m| !m.is_finite()) {
            bail!("{what}: `norm.mean` component {i} is not finite");
        }
        // Finite but past any observation (joint angles, rates, velocities): every
        // input is then far out and every step falls back to Phi, with no word.
        for (name, values) in [("norm.mean", &norm.mean), ("norm.std", &norm.std)] {
            if let Some((i, v)) = values.iter().enumerate().find(|(_, v)| v.abs() > MAX_NORM) {
                bail!("{what}: `{name}` component {i} ({}) is {v:e}, past {MAX_NORM:e}: no observation is that large (a corrupt file?)", layout.obs_names.get(i).map(String::as_str).unwrap_or("?"));
            }
        }
        let metrics_window = meta.get("metrics_window").cloned();
        let ck = Self { config, dims, layout, norm, step, adam_steps, tensors, acting_only, metrics_window };
        ck.check_network_shapes().with_context(|| format!("{what}: its config and its tensors disagree"))?;
        Ok(ck)
    }

    /// Every network's layer shapes as its config says, before any is built: a config
    /// naming absurd sizes must not allocate them.
    fn check_network_shapes(&self) -> Result<()> {
        let (c, d) = (&self.config, &self.dims);
        let (s, a, z) = (d.state, d.action, d.latent);
        // (layers' tensor prefix, input, output, hidden, layers), as in `Dldl::new`.
        let mut nets = vec![("nets.policy.net.layers", s + z, 2 * a, c.policy_hidden, c.policy_layers)];
        if !self.acting_only {
            nets.extend([
                ("nets.q1.layers", s + a + z, 1, c.critic_hidden, c.critic_layers),
                ("nets.q2.layers", s + a + z, 1, c.critic_hidden, c.critic_layers),
                ("nets.posterior.net.layers", s + a, 2 * z, c.posterior_hidden, c.posterior_layers),
                ("nets.likelihood.layers", z, s + a, c.likelihood_hidden, c.likelihood_layers),
            ]);
        }
        for (prefix, input, output, hidden, layers) in nets {
            // Layer by layer, stopping at the first missing tensor: a layer count of 2^40
            // must not be walked (or collected) either.
            for i in 0..=layers {
                let (from, to) = (if i == 0 { input } else { hidden }, if i == layers { output } else { hidden });
                for (part, shape) in [("weight", vec![from, to]), ("bias", vec![to])] {
                    let name = format!("{prefix}.{i}.{part}");
                    let t = self.tensors.get(&name).with_context(|| format!("no `{name}` tensor for a {layers}-hidden-layer network of width {hidden}"))?;
                    ensure!(t.shape == shape, "`{name}` is {:?}, the config makes it {shape:?}", t.shape);
                }
            }
            let extra = format!("{prefix}.{}.weight", layers + 1);
            ensure!(!self.tensors.contains_key(&extra), "`{extra}`: the network has more layers than the config's {layers} hidden ones");
        }
        Ok(())
    }

    /// Writes what acting needs, the policy and the state normaliser, with the same
    /// metadata: a model small enough to ship. It cannot be resumed or encoded with.
    /// Weight matrices go as f16, as the acting policy holds them anyway; biases stay
    /// f32, as it holds those, so the export acts with the checkpoint's bits (models
    /// exported before 2026-12-18 have f16 biases too).
    pub fn export_acting(&self, path: &Path) -> Result<()> {
        let mut bytes: Vec<(String, Dtype, Vec<u8>, Vec<usize>)> = vec![];
        for (name, t) in self.tensors.iter().filter(|(n, _)| n.starts_with("nets.policy.")) {
            let (dtype, raw) = if name.ends_with("weight") {
                // Past f16's 65504 a weight would be exported as infinite.
                if let Some(i) = t.values.iter().position(|&v| !half::f16::from_f32(v).is_finite()) {
                    bail!("`{name}` holds {} at index {i}, past what an f16 holds: this policy cannot be exported", t.values[i]);
                }
                (Dtype::F16, t.values.iter().flat_map(|&v| half::f16::from_f32(v).to_le_bytes()).collect())
            } else {
                (Dtype::F32, t.values.iter().flat_map(|&v| v.to_le_bytes()).collect())
            };
            bytes.push((name.clone(), dtype, raw, t.shape.clone()));
        }
        ensure!(!bytes.is_empty(), "the checkpoint has no policy to export");
        for (name, v) in [("norm.mean", &self.norm.mean), ("norm.std", &self.norm.std)] {
            bytes.push((name.into(), Dtype::F32, v.iter().flat_map(|x| x.to_le_bytes()).collect(), vec![v.len()]));
        }
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), FORMAT.to_string());
        meta.insert("config".to_string(), self.config.to_toml());
        meta.insert("layout".to_string(), serde_json::to_string(&self.layout)?);
        meta.insert("dims".to_string(), format!("{} {} {}", self.dims.state, self.dims.action, self.dims.latent));
        meta.insert("step".to_string(), self.step.to_string());
        meta.insert("adam_steps".to_string(), "{}".to_string());
        meta.insert("acting_only".to_string(), "true".to_string());
        let views: Vec<(String, TensorView)> = bytes
            .iter()
            .map(|(n, d, b, s)| Ok((n.clone(), TensorView::new(*d, s.clone(), b)?)))
            .collect::<Result<_, safetensors::SafeTensorError>>()?;
        let data = serialize_sorted(views, meta).context("cannot serialise the exported policy")?;
        create_parent(path)?;
        write_atomic(path, data)
    }

    /// A fingerprint of the acting policy (16 hex digits): FNV-1a over its tensors'
    /// names, shapes and values rounded to f16, as every export holds its weights
    /// (biases too before 2026-12-18), so a checkpoint and its exports agree and a
    /// retrained policy does not. Not a cryptographic hash: it catches mistakes.
    pub fn policy_id(&self) -> String {
        let mut h = crate::fsutil::Fnv1a::default();
        for (name, t) in self.tensors.iter().filter(|(n, _)| n.starts_with("nets.policy.")) {
            h.eat(name.as_bytes());
            for s in &t.shape {
                h.eat(&(*s as u64).to_le_bytes());
            }
            for v in &t.values {
                h.eat(&half::f16::from_f32(*v).to_le_bytes());
            }
        }
        h.hex()
    }

    /// Why its policy is as initialised, if it is: the run stopped within T_init (only
    /// the inference networks train there). `path` names it.
    pub fn untrained(&self, path: &Path) -> Option<String> {
        (self.step <= self.config.init_steps).then(|| {
            format!("{} is at step {}, within its {} T_init steps: its policy has not been trained yet", path.display(), self.step, self.config.init_steps)
        })
    }

    fn ensure_full(&self, what: &str) -> Result<()> {
        ensure!(!self.acting_only, "this checkpoint holds only the policy (`dldl export`); {what} needs the full training checkpoint");
        Ok(())
    }

    /// The checkpoint's networks must fit the dataset's observation and action layout.
    pub fn check_layout(&self, dataset: &Layout, path: &Path) -> Result<()> {
        dataset.check_matches(&self.layout, "the dataset").with_context(|| format!("checkpoint {}", path.display()))
    }

    /// The training state, ready to continue (`--resume`).
    pub fn into_trainer(self, device: &Device) -> Result<Dldl> {
        self.ensure_full("resuming")?;
        if let Some((name, i)) = non_finite(self.tensors.iter()) {
            bail!("tensor `{name}` holds a non-finite value at index {i}: the run had diverged when this was saved; it cannot go on from here");
        }
        let mut dldl = Dldl::new(self.config.clone(), self.dims, device);
        let (dev, inner) = (dldl.device.clone(), dldl.device.clone().inner());
        dldl.nets = load::<Networks>(std::mem::take(&mut dldl.nets), &self.tensors, "nets.", &dev, true)?;
        dldl.targets = load::<Targets>(std::mem::take(&mut dldl.targets), &self.tensors, "targets.", &inner, false)?;
        let nets = export(&dldl.nets);
        let o = &mut dldl.optim;
        for (name, adam) in [
            ("policy", &mut o.policy),
            ("q1", &mut o.q1),
            ("q2", &mut o.q2),
            ("posterior", &mut o.posterior),
            ("likelihood", &mut o.likelihood),
            ("policy_mi", &mut o.policy_mi),
        ] {
            adam.steps = *self.adam_steps.get(name).with_context(|| format!("no Adam step count for {name}"))?;
            adam.moments.clear();
            if adam.steps == 0 {
                continue;
            }
            let prefix = format!("{}.", adam_module(name));
            for (pname, param) in nets.iter().filter(|(n, _)| n.starts_with(&prefix)) {
                let local = &pname[prefix.len()..];
                let m = self.tensors.get(&format!("adam.{name}.m.{local}"));
                let v = self.tensors.get(&format!("adam.{name}.v.{local}"));
                let (Some(m), Some(v)) = (m, v) else {
                    bail!("Adam state {name} lacks the moments of {local}");
                };
                // A misshapen moment would otherwise be reset to zero by Adam (no longer bit for bit).
                for (kind, t) in [("m", m), ("v", v)] {
                    if t.shape != param.shape || t.values.len() != param.values.len() {
                        bail!("tensor `adam.{name}.{kind}.{local}` has shape {:?}, its parameter {:?}", t.shape, param.shape);
                    }
                }
                // A second moment is a mean of squares: a negative one is a corrupt file
                // (its sqrt made NaN steps, reported as a diverged run).
                if let Some(i) = v.values.iter().position(|x| *x < 0.0) {
                    bail!("tensor `adam.{name}.v.{local}` holds a negative second moment ({}) at index {i}: the file is corrupt", v.values[i]);
                }
                adam.moments.push(Moments { m: m.values.clone(), v: v.values.clone() });
            }
        }
        dldl.step = self.step;
        Ok(dldl)
    }

    /// The policy network alone, for acting (inner backend, no autodiff).
    pub fn policy(&self, device: &Device) -> Result<Gaussian> {
        let c = &self.config;
        let net = Gaussian::new(self.dims.state + self.dims.latent, self.dims.action, c.policy_hidden, c.policy_layers, 0, device);
        load(net, &self.tensors, "nets.policy.", device, false)
    }

    /// The posterior network alone, for encoding (inner backend, no autodiff).
    pub fn posterior(&self, device: &Device) -> Result<Gaussian> {
        self.ensure_full("encoding")?;
        // Not checked on reading (acting does not use it): NaN here would encode NaN latents.
        if let Some((name, i)) = non_finite(self.tensors.iter().filter(|(n, _)| n.starts_with("nets.posterior."))) {
            bail!("tensor `{name}` holds a non-finite value at index {i}: the posterior cannot encode (the run had diverged when this was saved)");
        }
        let c = &self.config;
        let net = Gaussian::new(self.dims.state + self.dims.action, self.dims.latent, c.posterior_hidden, c.posterior_layers, 0, device);
        load(net, &self.tensors, "nets.posterior.", device, false)
    }
}

/// Every network's parameters, to compare two training states exactly.
pub fn parameters(dldl: &Dldl) -> Vec<(String, HostTensor)> {
    let mut all: Vec<(String, HostTensor)> = export(&dldl.nets).into_iter().map(|(n, t)| (format!("nets.{n}"), t)).collect();
    all.extend(export(&dldl.targets).into_iter().map(|(n, t)| (format!("targets.{n}"), t)));
    all
}
