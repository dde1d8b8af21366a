//! The policy as an ONNX graph, written with the ONNX types tract-onnx generates with prost, and
//! run with tract.
//!
//! The graph holds the observation normalizer and the actor: one input `observation` of shape
//! `[1, N]` (the stacked history, raw, as `deploy.json` describes it), one output `actions` of
//! shape `[1, 12]` (the joint target offsets before `action.scale`). The normalizer runs in
//! double precision, as it does in training: `clip((x − mean) / (√var + 0.01), ±10)`; the
//! layers run in single precision: `Gemm` and `Elu`, none after the last.

use std::path::Path;
use std::sync::Arc;

use prost::Message;
use quadnav_rl::Policy;
use tract_onnx::pb;
use tract_onnx::pb::tensor_proto::DataType;
use tract_onnx::prelude::*;

use crate::DeployError;

pub const INPUT: &str = "observation";
pub const OUTPUT: &str = "actions";

/// ONNX opset the graph is written for (Clip with its bounds as inputs needs 11 or later).
const OPSET: i64 = 13;
/// ONNX IR version matching opset 13.
const IR_VERSION: i64 = 7;

/// The normalizer's clip (`quadnav_rl::normalizer`'s) and its offset under the square root.
const NORM_CLIP: f64 = 10.0;
const NORM_EPS: f64 = 1e-2;

fn tensor_f32(name: &str, dims: &[usize], values: &[f32]) -> pb::TensorProto {
    pb::TensorProto {
        name: name.into(),
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: DataType::Float as i32,
        raw_data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        ..Default::default()
    }
}

fn tensor_f64(name: &str, dims: &[usize], values: &[f64]) -> pb::TensorProto {
    pb::TensorProto {
        name: name.into(),
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: DataType::Double as i32,
        raw_data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        ..Default::default()
    }
}

fn node(op: &str, inputs: &[&str], output: &str, attribute: Vec<pb::AttributeProto>) -> pb::NodeProto {
    pb::NodeProto {
        name: output.into(),
        op_type: op.into(),
        input: inputs.iter().map(|s| s.to_string()).collect(),
        output: vec![output.into()],
        attribute,
        ..Default::default()
    }
}

fn int_attribute(name: &str, i: i64) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Int as i32,
        i,
        ..Default::default()
    }
}

fn float_attribute(name: &str, f: f32) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Float as i32,
        f,
        ..Default::default()
    }
}

fn value_info(name: &str, dims: [usize; 2]) -> pb::ValueInfoProto {
    use pb::tensor_shape_proto::{Dimension, dimension::Value};
    let dim =
        dims.iter().map(|&d| Dimension { value: Some(Value::DimValue(d as i64)), ..Default::default() }).collect();
    pb::ValueInfoProto {
        name: name.into(),
        r#type: Some(pb::TypeProto {
            value: Some(pb::type_proto::Value::TensorType(pb::type_proto::Tensor {
                elem_type: DataType::Float as i32,
                shape: Some(pb::TensorShapeProto { dim }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

/// The policy's normalizer and actor as a serialized ONNX model.
pub fn export(policy: &Policy) -> Result<Vec<u8>, DeployError> {
    let layers = &policy.network.actor.layers;
    let input = policy.network.actor_input();
    let norm = &policy.actor_norm;
    let inv_std: Vec<f64> = norm.var.iter().map(|v| 1.0 / (v.sqrt() + NORM_EPS)).collect();
    let mut initializer = vec![
        tensor_f64("norm.mean", &[input], &norm.mean),
        tensor_f64("norm.inv_std", &[input], &inv_std),
        tensor_f64("norm.min", &[], &[-NORM_CLIP]),
        tensor_f64("norm.max", &[], &[NORM_CLIP]),
    ];
    let double = int_attribute("to", DataType::Double as i64);
    let float = int_attribute("to", DataType::Float as i64);
    let mut nodes = vec![
        node("Cast", &[INPUT], "obs.f64", vec![double]),
        node("Sub", &["obs.f64", "norm.mean"], "obs.centred", vec![]),
        node("Mul", &["obs.centred", "norm.inv_std"], "obs.scaled", vec![]),
        node("Clip", &["obs.scaled", "norm.min", "norm.max"], "obs.clipped", vec![]),
        node("Cast", &["obs.clipped"], "obs.normalized", vec![float]),
    ];
    let mut x = "obs.normalized".to_string();
    let last = layers.len() - 1;
    for (i, layer) in layers.iter().enumerate() {
        let (wn, bn) = (format!("actor.{i}.weight"), format!("actor.{i}.bias"));
        initializer.push(tensor_f32(&wn, &[layer.output, layer.input], &layer.weight));
        initializer.push(tensor_f32(&bn, &[layer.output], &layer.bias));
        let linear = if i == last { OUTPUT.to_string() } else { format!("actor.{i}.linear") };
        nodes.push(node("Gemm", &[&x, &wn, &bn], &linear, vec![int_attribute("transB", 1)]));
        x = if i == last {
            linear
        } else {
            let activated = format!("actor.{i}.elu");
            nodes.push(node("Elu", &[&linear], &activated, vec![float_attribute("alpha", 1.0)]));
            activated
        };
    }
    let actions = layers[last].output;
    let model = pb::ModelProto {
        ir_version: IR_VERSION,
        opset_import: vec![pb::OperatorSetIdProto { domain: String::new(), version: OPSET }],
        producer_name: "quadnav".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        doc_string: "quadnav locomotion policy: normalizer and actor; see deploy.json".into(),
        graph: Some(pb::GraphProto {
            name: "quadnav_policy".into(),
            node: nodes,
            initializer,
            input: vec![value_info(INPUT, [1, input])],
            output: vec![value_info(OUTPUT, [1, actions])],
            ..Default::default()
        }),
        metadata_props: vec![pb::StringStringEntryProto { key: "layout".into(), value: policy.layout.to_string() }],
        ..Default::default()
    };
    Ok(model.encode_to_vec())
}

/// An exported policy, loaded and optimized by tract.
pub struct OnnxPolicy {
    plan: Arc<TypedRunnableModel>,
    input: usize,
    output: usize,
}

impl OnnxPolicy {
    pub fn load(path: &Path) -> Result<Self, DeployError> {
        let shown = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| DeployError::Io(shown.clone(), e.to_string()))?;
        Self::from_bytes(&bytes).map_err(|e| DeployError::Invalid(format!("{shown}: {e}")))
    }

    /// A model from its serialized form; the error says what is wrong with it in one line.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, String> {
        let one_line = |e: TractError| format!("{e:#}").replace('\n', "; ");
        let model = onnx().model_for_read(&mut &bytes[..]).map_err(one_line)?;
        let typed = model.into_optimized().map_err(one_line)?;
        let width = |fact: TractResult<&TypedFact>| -> Result<usize, String> {
            let fact = fact.map_err(one_line)?;
            let dims: Option<Vec<usize>> = fact.shape.as_concrete().map(<[usize]>::to_vec);
            match dims.as_deref() {
                Some([1, n]) if fact.datum_type == f32::datum_type() => Ok(*n),
                _ => Err(format!("expected one f32 tensor of shape [1, N], found {fact:?}")),
            }
        };
        if typed.inputs.len() != 1 || typed.outputs.len() != 1 {
            return Err(format!(
                "expected one input and one output, found {} and {}",
                typed.inputs.len(),
                typed.outputs.len()
            ));
        }
        let input = width(typed.input_fact(0)).map_err(|e| format!("input: {e}"))?;
        let output = width(typed.output_fact(0)).map_err(|e| format!("output: {e}"))?;
        let plan = typed.into_runnable().map_err(one_line)?;
        Ok(Self { plan, input, output })
    }

    /// Width of the observation the model takes.
    pub fn input_size(&self) -> usize {
        self.input
    }

    /// Number of actions it returns.
    pub fn output_size(&self) -> usize {
        self.output
    }

    /// The actions for one stacked observation.
    pub fn run(&self, observation: &[f32]) -> Result<Vec<f32>, DeployError> {
        if observation.len() != self.input {
            return Err(DeployError::Invalid(format!(
                "the policy takes {} observation values, got {}",
                self.input,
                observation.len()
            )));
        }
        let fail = |e: TractError| DeployError::Invalid(format!("running the policy: {e}"));
        let x = Tensor::from_shape(&[1, self.input], observation).map_err(fail)?;
        let outputs = self.plan.run(tvec!(x.into())).map_err(fail)?;
        let actions = outputs[0].to_plain_array_view::<f32>().map_err(fail)?;
        Ok(actions.iter().copied().collect())
    }
}
