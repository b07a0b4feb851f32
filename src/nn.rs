//! ONNX networks on tract: loaded once with fixed input shapes (typed, optimized,
//! runnable), run on f32 buffers, and inspected (which operators the optimized plan
//! uses, to check that quantized graphs run on integer kernels).

use std::path::{Path, PathBuf};
use thiserror::Error;
use tract_onnx::prelude::*;

/// Errors of the nn module; each names the model file.
#[derive(Debug, Error)]
pub enum NnError {
    #[error("cannot load ONNX model {path}: {message}")]
    Load { path: PathBuf, message: String },
    #[error("{path}: input {index} has {got} values, the model takes {want} (shape {shape:?})")]
    InputSize { path: PathBuf, index: usize, got: usize, want: usize, shape: Vec<usize> },
    #[error("{path}: {want} inputs expected, {got} given")]
    InputCount { path: PathBuf, want: usize, got: usize },
    #[error("running {path}: {message}")]
    Run { path: PathBuf, message: String },
}

/// Multiply-accumulate nodes of an optimized plan by arithmetic.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct KernelCensus {
    pub integer: usize,
    pub float: usize,
    pub nodes: Vec<String>,
}

type Plan = SimplePlan<TypedFact, Box<dyn TypedOp>, Graph<TypedFact, Box<dyn TypedOp>>>;

/// A runnable network.
#[derive(Debug)]
pub struct Net {
    pub path: PathBuf,
    pub input_shapes: Vec<Vec<usize>>,
    plan: Plan,
}

impl Net {
    /// Loads `path` with the given input shapes (f32), optimized for this CPU.
    pub fn load(path: &Path, input_shapes: &[Vec<usize>]) -> Result<Net, NnError> {
        let err = |e: TractError| NnError::Load { path: path.to_path_buf(), message: format!("{e:#}") };
        let mut model = tract_onnx::onnx().model_for_path(path).map_err(err)?;
        for (i, s) in input_shapes.iter().enumerate() {
            model = model.with_input_fact(i, f32::fact(s).into()).map_err(err)?;
        }
        let plan = model.into_optimized().map_err(err)?.into_runnable().map_err(err)?;
        Ok(Net { path: path.to_path_buf(), input_shapes: input_shapes.to_vec(), plan })
    }

    /// Runs the net; returns every output flattened. Copies the inputs into fresh tensors
    /// and allocates the outputs: fine on the ground; the flight estimator keeps its own
    /// buffers around this.
    pub fn run(&self, inputs: &[&[f32]]) -> Result<Vec<Vec<f32>>, NnError> {
        if inputs.len() != self.input_shapes.len() {
            return Err(NnError::InputCount { path: self.path.clone(), want: self.input_shapes.len(), got: inputs.len() });
        }
        let mut tv: TVec<TValue> = tvec!();
        for (index, (data, shape)) in inputs.iter().zip(&self.input_shapes).enumerate() {
            let want: usize = shape.iter().product();
            if data.len() != want {
                return Err(NnError::InputSize { path: self.path.clone(), index, got: data.len(), want, shape: shape.clone() });
            }
            let t = tract_ndarray::ArrayD::from_shape_vec(shape.as_slice(), data.to_vec())
                .map_err(|e| NnError::Run { path: self.path.clone(), message: e.to_string() })?;
            tv.push(Tensor::from(t).into());
        }
        let out = self.plan.run(tv).map_err(|e| NnError::Run { path: self.path.clone(), message: format!("{e:#}") })?;
        out.iter()
            .map(|t| {
                let t = t.cast_to::<f32>().map_err(|e| NnError::Run { path: self.path.clone(), message: format!("{e:#}") })?;
                Ok(t.as_slice::<f32>().map_err(|e| NnError::Run { path: self.path.clone(), message: format!("{e:#}") })?.to_vec())
            })
            .collect()
    }

    /// Operator names of the optimized plan, one per node (e.g. "Conv", "OptMatMul").
    pub fn op_names(&self) -> Vec<String> {
        self.plan.model().nodes().iter().map(|n| n.op().name().to_string()).collect()
    }

    /// Counts the plan's matrix-multiply kernels by arithmetic. tract lowers every
    /// convolution and matmul to `OptMatMul` fed by `OptMatMulPack` nodes; the datum type
    /// a pack node reads tells integer (i8/u8) from float kernels. An unlowered `Conv`,
    /// `MatMul` or `Gemm` counts by its first input.
    pub fn kernel_census(&self) -> KernelCensus {
        let m = self.plan.model();
        let mut c = KernelCensus::default();
        for n in m.nodes() {
            let op = n.op().name().to_string();
            let packs = op == "OptMatMulPack";
            let unlowered = ["Conv", "MatMul", "Gemm", "ConvHir", "QLinearConv", "QLinearMatMul"].contains(&op.as_str());
            if !(packs || unlowered) {
                continue;
            }
            let dt = n.inputs.first().and_then(|i| m.outlet_fact(*i).ok()).map(|f| f.datum_type);
            let integer = dt.is_some_and(|d| matches!(d, DatumType::I8 | DatumType::U8 | DatumType::QI8(_) | DatumType::QU8(_)));
            if integer {
                c.integer += 1;
            } else {
                c.float += 1;
            }
            c.nodes.push(format!("{} {} {:?}", n.name, op, dt));
        }
        c
    }
}
