//! ONNX networks on tract: loaded once with fixed input shapes (typed, optimized,
//! runnable), run on f32 buffers, and inspected (which operators the optimized plan
//! uses, to check that quantized graphs run on integer kernels).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use thiserror::Error;
use tract_onnx::prelude::*;

/// Errors of the nn module; each names the model file.
#[derive(Debug, Error)]
pub enum NnError {
    #[error("cannot load ONNX model {path}")]
    Load {
        path: PathBuf,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    #[error("{path}: input {index} has {got} values, the model takes {want} (shape {shape:?})")]
    InputSize { path: PathBuf, index: usize, got: usize, want: usize, shape: Vec<usize> },
    #[error("{path}: {want} inputs expected, {got} given")]
    InputCount { path: PathBuf, want: usize, got: usize },
    #[error("running {path}")]
    Run {
        path: PathBuf,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    #[error("running {path}: {message}")]
    Session { path: PathBuf, message: String },
}

/// Multiply-accumulate nodes of an optimized plan by arithmetic.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct KernelCensus {
    pub integer: usize,
    pub float: usize,
    pub nodes: Vec<String>,
}

type Model = Graph<TypedFact, Box<dyn TypedOp>>;
type Plan = SimplePlan<TypedFact, Box<dyn TypedOp>, Model>;
type State = SimpleState<TypedFact, Box<dyn TypedOp>, Model, Arc<Plan>>;

/// A runnable network.
#[derive(Debug, Clone)]
pub struct Net {
    pub path: PathBuf,
    pub input_shapes: Vec<Vec<usize>>,
    plan: Arc<Plan>,
}

impl Net {
    /// Loads `path` with the given input shapes (f32), optimized for this CPU.
    pub fn load(path: &Path, input_shapes: &[Vec<usize>]) -> Result<Net, NnError> {
        let err = |e: TractError| NnError::Load { path: path.to_path_buf(), source: e.into() };
        let mut model = tract_onnx::onnx().model_for_path(path).map_err(err)?;
        for (i, s) in input_shapes.iter().enumerate() {
            model = model.with_input_fact(i, f32::fact(s).into()).map_err(err)?;
        }
        let plan = model.into_optimized().map_err(err)?.into_runnable().map_err(err)?;
        Ok(Net { path: path.to_path_buf(), input_shapes: input_shapes.to_vec(), plan: Arc::new(plan) })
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
                .map_err(|e| NnError::Run { path: self.path.clone(), source: e.into() })?;
            tv.push(Tensor::from(t).into());
        }
        let out = self.plan.run(tv).map_err(|e| NnError::Run { path: self.path.clone(), source: e.into() })?;
        out.iter()
            .map(|t| {
                let t = t.cast_to::<f32>().map_err(|e| NnError::Run { path: self.path.clone(), source: e.into() })?;
                Ok(t.as_slice::<f32>().map_err(|e| NnError::Run { path: self.path.clone(), source: e.into() })?.to_vec())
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

/// A network with its run state and fixed input and output buffers, made once at
/// start-up: the flight estimator writes inputs in place, runs, and reads outputs in
/// place, so its own code allocates nothing per frame. tract itself still makes its
/// intermediate tensors per run (a fixed number for a fixed graph, all freed by the end
/// of the run; `tests/alloc.rs` counts them).
#[derive(Debug)]
pub struct Session {
    net: Net,
    state: State,
    inputs: Vec<Arc<Tensor>>,
    outputs: Vec<Vec<f32>>,
}

impl Session {
    /// Builds the state and buffers, and runs once on zeros to learn the output sizes.
    pub fn new(net: Net) -> Result<Session, NnError> {
        let err = |e: TractError| NnError::Run { path: net.path.clone(), source: e.into() };
        let state = SimpleState::new(net.plan.clone()).map_err(err)?;
        let inputs = net.input_shapes.iter().map(|s| Tensor::zero::<f32>(s).map(Arc::new)).collect::<TractResult<Vec<_>>>().map_err(err)?;
        let mut s = Session { net, state, inputs, outputs: Vec::new() };
        let n = s.net.plan.model().outputs.len();
        s.outputs = vec![Vec::new(); n];
        s.run_raw(true)?;
        Ok(s)
    }

    /// The network this session runs.
    pub fn net(&self) -> &Net {
        &self.net
    }

    /// The input buffer `index` (f32, the model's fixed shape, row-major).
    pub fn input_mut(&mut self, index: usize) -> Result<&mut [f32], NnError> {
        let path = &self.net.path;
        let n = self.inputs.len();
        let t = self.inputs.get_mut(index).ok_or_else(|| NnError::InputCount { path: path.clone(), want: n, got: index + 1 })?;
        // Unique between runs: the state's references are dropped after each run.
        let t = Arc::get_mut(t).ok_or_else(|| NnError::Session { path: path.clone(), message: "input tensor still shared after a run".into() })?;
        t.as_slice_mut::<f32>().map_err(|e| NnError::Run { path: path.clone(), source: e.into() })
    }

    /// The output buffer `index` of the last run.
    pub fn output(&self, index: usize) -> &[f32] {
        self.outputs.get(index).map(|v| v.as_slice()).unwrap_or(&[])
    }

    /// Runs on the current inputs; outputs are copied into the fixed buffers.
    pub fn run(&mut self) -> Result<(), NnError> {
        self.run_raw(false)
    }

    fn run_raw(&mut self, first: bool) -> Result<(), NnError> {
        let path = &self.net.path;
        let err = |e: TractError| NnError::Run { path: path.clone(), source: e.into() };
        let tv: TVec<TValue> = self.inputs.iter().map(|t| TValue::Const(t.clone())).collect();
        let out = self.state.run(tv);
        // tract keeps the inputs in its session state; drop them so the buffers are
        // ours again (clear keeps the map's capacity: no allocation).
        self.state.session_state.inputs.clear();
        let out = out.map_err(err)?;
        for (k, t) in out.iter().enumerate() {
            let Some(buf) = self.outputs.get_mut(k) else { break };
            let src: &[f32] = match t.as_slice::<f32>() {
                Ok(s) => s,
                Err(e) => return Err(err(e)),
            };
            if first {
                buf.resize(src.len(), 0.0);
            }
            if buf.len() != src.len() {
                return Err(NnError::Session { path: path.clone(), message: format!("output {k} changed size from {} to {}", buf.len(), src.len()) });
            }
            buf.copy_from_slice(src);
        }
        Ok(())
    }
}

/// The input shapes an ONNX file declares (fixed dimensions only; a symbolic one is 0).
pub fn declared_input_shapes(path: &Path) -> Result<Vec<Vec<usize>>, NnError> {
    let err = |e: TractError| NnError::Load { path: path.to_path_buf(), source: e.into() };
    let model = tract_onnx::onnx().model_for_path(path).map_err(err)?;
    let mut out = Vec::new();
    for i in 0..model.inputs.len() {
        let f = model.input_fact(i).map_err(err)?;
        out.push(f.shape.as_concrete_finite().map_err(err)?.map(|s| s.to_vec()).unwrap_or_default());
    }
    Ok(out)
}
