//! burn module visitors over the policy's float parameters: collecting them by module path
//! (as burn's own record collector names them), their shapes without materialising them, and
//! a mapper that replaces them; the model-shape description ([`model_shape`]) and its hash
//! ([`shape_hash`]).

use std::collections::HashMap;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::tensor::{Tensor, TensorData};
use sha2::{Digest, Sha256};

use super::files::hex;
use super::meta::ParamShape;
use super::safetensors_codec::st_dtype;
use policy::Policy;

/// SHA-256 (hex) of a model-shape description: one `name dtype [d0, d1, …]` line per
/// parameter, in order.
pub fn shape_hash(shape: &[ParamShape]) -> String {
    let mut h = Sha256::new();
    for p in shape {
        h.update(format!("{} {} {:?}\n", p.name, p.dtype, p.shape).as_bytes());
    }
    hex(&h.finalize())
}

/// The model-shape description of `policy` (reads the parameter values to learn dtypes).
pub fn model_shape(policy: &Policy) -> Vec<ParamShape> {
    describe(&collect_tensors(policy))
}

/// One parameter tensor with its module path and id.
pub(super) struct CollectedTensor {
    pub(super) path: String,
    pub(super) id: ParamId,
    pub(super) data: TensorData,
}

/// Collects float parameters by module path, exactly as burn's own record collector does.
#[derive(Default)]
struct Collector {
    path: Vec<String>,
    tensors: Vec<CollectedTensor>,
}

impl ModuleVisitor for Collector {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_owned());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.tensors.push(CollectedTensor {
            path: self.path.join("."),
            id: param.id,
            data: param.transform_for_save().val().into_data(),
        });
    }
}

/// Shapes of a module's float parameters without materialising them (dtype reported as the
/// checkpoint's, which is not compared).
#[derive(Default)]
struct ShapeCollector {
    path: Vec<String>,
    shapes: Vec<(String, Vec<usize>)>,
}

impl ModuleVisitor for ShapeCollector {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_owned());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.shapes
            .push((self.path.join("."), param.lazy_shape().to_vec()));
    }
}

/// Replaces float parameters with tensors by module path, keeping recorded ids.
pub(super) struct Loader {
    pub(super) path: Vec<String>,
    pub(super) tensors: HashMap<String, (TensorData, Option<ParamId>)>,
    pub(super) problems: Vec<String>,
}

impl ModuleMapper for Loader {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_owned());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let path = self.path.join(".");
        let Some((data, id)) = self.tensors.remove(&path) else {
            self.problems.push(format!("{path}: missing from the file"));
            return param;
        };
        let want = param.lazy_shape().to_vec();
        if data.shape().as_slice() != want.as_slice() {
            self.problems.push(format!(
                "{path}: file {:?} vs model {want:?}",
                data.shape().as_slice()
            ));
            return param;
        }
        let device = param.lazy_device();
        let dtype = data.dtype();
        let tensor = Tensor::from_data(data, (&device, dtype));
        let id = id.unwrap_or(param.id);
        param.transform_for_load(tensor, id)
    }
}

/// The policy's float parameters with their module paths and ids, in module order.
pub(super) fn collect_tensors(policy: &Policy) -> Vec<CollectedTensor> {
    let mut c = Collector::default();
    policy.visit(&mut c);
    c.tensors
}

/// The policy's float parameter shapes by module path, in module order, without
/// materialising them.
pub(super) fn lazy_shapes(policy: &Policy) -> Vec<(String, Vec<usize>)> {
    let mut c = ShapeCollector::default();
    policy.visit(&mut c);
    c.shapes
}

/// The model-shape description of collected parameters.
pub(super) fn describe(tensors: &[CollectedTensor]) -> Vec<ParamShape> {
    tensors
        .iter()
        .map(|t| ParamShape {
            name: t.path.clone(),
            shape: t.data.shape().to_vec(),
            dtype: st_dtype(t.data.dtype())
                .map_or_else(|| format!("{:?}", t.data.dtype()), |d| d.to_string()),
        })
        .collect()
}
