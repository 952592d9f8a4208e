//! A trained Go1 policy out of dmcm (`dmcm go1 export`): the actor, with the concurrent
//! estimator inside where it has one, as TorchScript (tch's tracing: `torch.jit.load`,
//! libtorch) and as ONNX, the estimator alone likewise, and `policy.json`
//! (`interface::PolicyInterface`) that says what goes in and what comes out.

pub mod interface;
mod onnx;

use crate::policy_eval::{policy_settings, PolicyEvalError, TrainedPolicy};
use dmcm_schema::ModelCheckpoint;
use interface::{ExportedFiles, PolicyInterface};
use std::path::{Path, PathBuf};
use tch::{CModule, Tensor};

#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    Policy(#[from] PolicyEvalError),
    #[error("tracing the {0} into TorchScript: {1}")]
    Trace(&'static str, tch::TchError),
    #[error(transparent)]
    Weight(#[from] onnx::WeightError),
    #[error("writing {0}: {1}")]
    Write(PathBuf, String),
}

/// What `export` wrote.
#[derive(Clone, Debug)]
pub struct Exported {
    pub interface: PolicyInterface,
    /// Every file, `policy.json` last.
    pub paths: Vec<PathBuf>,
}

/// Writes the policy of `ck` into `dir` (made if missing; files of the same names are
/// replaced, nothing else there is touched).
pub fn export(ck: &ModelCheckpoint, dir: &Path) -> Result<Exported, ExportError> {
    let settings = policy_settings(ck)?;
    let policy = TrainedPolicy::from_checkpoint_with_contexts(ck)?;
    let width = settings.obs_dim as i64;
    let write_err = |p: &Path, e: String| ExportError::Write(p.to_path_buf(), e);
    std::fs::create_dir_all(dir).map_err(|e| write_err(dir, e.to_string()))?;
    let (actor, estimator) = policy.parts();
    let mut paths = Vec::new();
    let mut save = |name: &str, file: File| -> Result<String, ExportError> {
        let path = dir.join(name);
        match file {
            File::Bytes(b) => std::fs::write(&path, b).map_err(|e| write_err(&path, e.to_string()))?,
            File::TorchScript(m) => m.save(&path).map_err(|e| write_err(&path, e.to_string()))?,
        }
        paths.push(path);
        Ok(name.to_string())
    };
    let example = Tensor::zeros([2, width], (tch::Kind::Float, tch::Device::Cpu));
    let traced = tch::no_grad(|| {
        CModule::create_by_tracing("DmcmPolicy", "forward", std::slice::from_ref(&example), &mut |x| {
            vec![policy.mean_actions(&x[0])]
        })
    })
    .map_err(|e| ExportError::Trace("policy", e))?;
    let policy_torchscript = save("policy.pt", File::TorchScript(traced))?;

    let mut g = onnx::Graph::new();
    let actor_input = match estimator {
        Some(e) => {
            let estimates = estimator_graph(&mut g, e)?;
            let both = g.side_by_side("obs", &estimates);
            // Column c of the actor's input: c itself, or the estimate of c (after obs).
            let estimated = e.estimated();
            let pick: Vec<i64> =
                (0..width).map(|c| estimated.iter().position(|&x| x == c).map_or(c, |j| width + j as i64)).collect();
            g.columns(&both, &pick, "actor.input_columns")
        }
        None => "obs".to_string(),
    };
    let actions = g.mlp(&actor_input, actor.layers(), "actor")?;
    let doc = format!("dmcm Go1 policy, {} PPO iterations: obs [batch, {width}] -> actions [batch, 12]", ck.step);
    let policy_onnx = save("policy.onnx", File::Bytes(g.model(("obs", width), &actions, ("actions", 12), &doc)))?;

    let (mut estimator_torchscript, mut estimator_onnx, mut estimated) = (None, None, Vec::new());
    if let Some(e) = estimator {
        estimated = e.estimated().into_iter().map(|c| c as usize).collect();
        let traced = tch::no_grad(|| {
            CModule::create_by_tracing("DmcmEstimator", "forward", std::slice::from_ref(&example), &mut |x| {
                vec![e.estimates(&x[0])]
            })
        })
        .map_err(|e| ExportError::Trace("estimator", e))?;
        estimator_torchscript = Some(save("estimator.pt", File::TorchScript(traced))?);
        let mut g = onnx::Graph::new();
        let estimates = estimator_graph(&mut g, e)?;
        let doc = format!("dmcm Go1 state estimator: obs [batch, {width}] -> columns {estimated:?}");
        let bytes = g.model(("obs", width), &estimates, ("estimates", estimated.len() as i64), &doc);
        estimator_onnx = Some(save("estimator.onnx", File::Bytes(bytes))?);
    }
    let files = ExportedFiles { policy_torchscript, policy_onnx, estimator_torchscript, estimator_onnx };
    let interface = PolicyInterface::new(&settings, ck.step, files, estimated);
    let json = serde_json::to_vec_pretty(&interface).map_err(|e| write_err(&dir.join("policy.json"), e.to_string()))?;
    save("policy.json", File::Bytes(json))?;
    Ok(Exported { interface, paths })
}

/// What one exported file holds.
enum File {
    Bytes(Vec<u8>),
    TorchScript(CModule),
}

/// The estimator's nodes on the graph's `obs`: its kept columns through its network; the
/// estimates' value.
fn estimator_graph(g: &mut onnx::Graph, e: &crate::nets::Estimator) -> Result<String, onnx::WeightError> {
    let kept = g.columns("obs", &e.kept(), "estimator.kept_columns");
    g.mlp(&kept, e.net().layers(), "estimator")
}
