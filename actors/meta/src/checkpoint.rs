//! A learner to a `ModelCheckpoint` and back, exactly: weights, Adam state and the step
//! counter (which seeds every later draw), so that training resumes bit-identically.

use super::config::MetaConfig;
use super::learner::{Learner, MetaError};
use super::params::{from_safetensors, to_safetensors};
use super::pool::Normalizer;
use dmcm_schema::ModelCheckpoint;
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

#[derive(Serialize, Deserialize)]
struct Bookkeeping {
    config: MetaConfig,
    factor_names: Vec<String>,
    dims: (usize, usize),
    runs: usize,
    double: bool,
    adam_step: u64,
    #[serde(default)]
    normalizer: Option<Normalizer>,
}

fn names(learner: &Learner) -> Vec<String> {
    learner.weights.named().into_iter().map(|(n, _)| n).collect()
}

impl Learner {
    /// Whether this model, trained on the factors `trained_on` (what `from_checkpoint`
    /// returned), fits a source with the factors `names` and points of `dims`.
    pub fn check_fits(&self, trained_on: &[String], names: &[String], dims: (usize, usize)) -> Result<(), MetaError> {
        if trained_on != names {
            return Err(MetaError::Config(format!(
                "checkpoint was trained on factors {trained_on:?}, the source has {names:?}"
            )));
        }
        if self.dims() != dims {
            return Err(MetaError::Config(format!(
                "checkpoint's network maps {:?} values, the source's points have {dims:?}",
                self.dims()
            )));
        }
        Ok(())
    }

    pub fn checkpoint(&self, factor_names: &[String]) -> Result<ModelCheckpoint, MetaError> {
        let book = Bookkeeping {
            config: self.cfg.clone(),
            factor_names: factor_names.to_vec(),
            dims: self.dims(),
            runs: self.runs,
            double: self.kind == Kind::Double,
            adam_step: self.adam.step,
            normalizer: self.normalizer.clone(),
        };
        let mut named: Vec<(String, &Tensor)> = self.weights.named();
        let base = names(self);
        for (i, n) in base.iter().enumerate() {
            named.push((format!("adam.m.{n}"), &self.adam.m[i]));
            named.push((format!("adam.v.{n}"), &self.adam.v[i]));
        }
        ModelCheckpoint::with_settings(
            format!("meta/{}", self.cfg.method.name()),
            self.step,
            &book,
            to_safetensors(&named)?,
        )
        .map_err(|e| MetaError::Config(format!("checkpoint settings do not encode: {e}")))
    }

    /// Rebuilds a learner from a checkpoint; also returns the factor names it was
    /// trained on.
    pub fn from_checkpoint(ck: &ModelCheckpoint) -> Result<(Learner, Vec<String>), MetaError> {
        let book: Bookkeeping =
            ck.settings().map_err(|e| MetaError::Config(format!("checkpoint settings do not parse: {e}")))?;
        let kind = if book.double { Kind::Double } else { Kind::Float };
        let mut learner = Learner::with_kind(book.config, &book.factor_names, book.dims, book.runs, kind)?;
        let base = names(&learner);
        let mut all = base.clone();
        for n in &base {
            all.push(format!("adam.m.{n}"));
            all.push(format!("adam.v.{n}"));
        }
        let tensors = from_safetensors(&ck.safetensors, &all)?;
        let (weights, state) = tensors.split_at(base.len());
        for ((name, param), saved) in learner.weights.named().into_iter().zip(weights) {
            if param.size() != saved.size() {
                return Err(MetaError::Config(format!(
                    "checkpoint tensor {name} has shape {:?}, the network needs {:?}",
                    saved.size(),
                    param.size()
                )));
            }
            let mut param = param.shallow_clone();
            tch::no_grad(|| param.copy_(saved));
        }
        for (i, pair) in state.chunks(2).enumerate() {
            learner.adam.m[i] = pair[0].shallow_clone();
            learner.adam.v[i] = pair[1].shallow_clone();
        }
        learner.adam.step = book.adam_step;
        learner.normalizer = book.normalizer;
        learner.step = ck.step;
        Ok((learner, book.factor_names))
    }
}
