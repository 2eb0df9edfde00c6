//! Walking a module's parameters by name: export to host memory, load back with
//! shape checks, and the soft (Polyak) target update.

use std::collections::BTreeMap;

use anyhow::{bail, Result};
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::{Device, Tensor, TensorData};

/// A parameter on the host: its shape and values.
#[derive(Clone, Debug, PartialEq)]
pub struct HostTensor {
    pub shape: Vec<usize>,
    pub values: Vec<f32>,
}

/// Every float parameter of `module`, keyed by its dotted path (`layers.0.weight`), in
/// traversal order.
pub fn export<M: Module>(module: &M) -> Vec<(String, HostTensor)> {
    struct Export {
        path: Vec<String>,
        out: Vec<(String, HostTensor)>,
    }
    impl ModuleVisitor for Export {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let t = param.val();
            let shape = t.dims().to_vec();
            let values = t.inner().into_data().try_to_vec::<f32>().expect("f32 parameters");
            self.out.push((self.path.join("."), HostTensor { shape, values }));
        }
    }
    let mut v = Export { path: vec![], out: vec![] };
    module.visit(&mut v);
    v.out
}

/// Replaces every parameter of `module` with `values[prefix + path]`; every name must be
/// present with the same shape. `trainable` parameters become autodiff leaves.
pub fn load<M: Module>(
    module: M,
    values: &BTreeMap<String, HostTensor>,
    prefix: &str,
    device: &Device,
    trainable: bool,
) -> Result<M> {
    struct Load<'a> {
        path: Vec<String>,
        prefix: &'a str,
        values: &'a BTreeMap<String, HostTensor>,
        device: &'a Device,
        trainable: bool,
        error: Option<String>,
    }
    impl ModuleMapper for Load<'_> {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.path.pop();
        }
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let name = format!("{}{}", self.prefix, self.path.join("."));
            let (id, tensor, mapper) = param.consume();
            let want = tensor.dims().to_vec();
            let tensor = match self.values.get(&name) {
                None => {
                    self.error.get_or_insert(format!("tensor `{name}` is missing"));
                    tensor
                }
                Some(h) if h.shape != want => {
                    self.error.get_or_insert(format!("tensor `{name}` has shape {:?}, the network needs {want:?}", h.shape));
                    tensor
                }
                Some(h) => leaf(Tensor::from_data(TensorData::new(h.values.clone(), h.shape.clone()), self.device), self.trainable),
            };
            Param::from_mapped_value(id, tensor, mapper)
        }
    }
    let mut l = Load { path: vec![], prefix, values, device, trainable, error: None };
    let module = module.map(&mut l);
    if let Some(e) = l.error {
        bail!(e);
    }
    Ok(module)
}

/// An inner-backend tensor as a parameter: an autodiff leaf that requires grad, or a constant.
pub fn leaf<const D: usize>(inner: Tensor<D>, trainable: bool) -> Tensor<D> {
    if trainable {
        Tensor::from_inner(inner).require_grad()
    } else {
        inner
    }
}

/// Soft target update `target <- (1 - tau) target + tau source`, parameter by parameter.
/// `target` lives on the inner backend (no autodiff); `source` may be either.
pub fn soft_update<M: Module>(target: M, source: &M, tau: f64) -> M {
    struct Sources(Vec<TensorData>);
    impl ModuleVisitor for Sources {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0.push(param.val().inner().into_data());
        }
    }
    struct Lerp {
        sources: std::vec::IntoIter<TensorData>,
        tau: f32,
    }
    impl ModuleMapper for Lerp {
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let source = self.sources.next().expect("target and source have the same parameters");
            param.map(|t| {
                let device = t.device();
                let mut data = t.into_data();
                let src = source.as_slice::<f32>().expect("f32");
                let dst = data.as_mut_slice::<f32>().expect("f32");
                let tau = self.tau;
                for (d, s) in dst.iter_mut().zip(src) {
                    *d += tau * (*s - *d);
                }
                Tensor::from_data(data, &device)
            })
        }
    }
    let mut sources = Sources(vec![]);
    source.visit(&mut sources);
    target.map(&mut Lerp { sources: sources.0.into_iter(), tau: tau as f32 })
}
