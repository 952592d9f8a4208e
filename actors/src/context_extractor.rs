//! The context-extractor actor: adapts a trained model's disentangled contexts (terrain,
//! robot) on every task that arrives on its task input (a `dataset_source` playing a
//! collected dataset, or collectors), `sets` times each from fresh points: on the task's
//! own points (default), or for DMCM along a chain of tasks that ends at it, as in
//! training (see `meta::extract`); with `compare` the other way is measured too,
//! and publishes them per task on its `contexts` stream (what a context-conditioned
//! policy draws from). The model is a checkpoint file, or the newest checkpoint that
//! arrives on its input (wire it to a meta-learner's `checkpoint` stream). It extracts
//! once its inputs have ended (every task is in, the learner has finished). Its result says how disentangled the
//! contexts are: per context, the share of its variance between tasks grouped by each
//! factor's value.

use crate::meta::extract::{between_group_share, extract_contexts, Extraction, Rounds, TaskExtraction};
use crate::meta::{DeviceSetting, Learner, SharedStore, TaskPool, TaskSampler, TaskStore};
use crate::meta_learner::read_checkpoint;
use crate::saved_contexts::{self, SavedKey};
use dmcm_common::actor::{
    run_blocking, Actor, ActorError, Ctx, Inbound, Input, InputPort, Output, OutputSpec, Outputs,
};
use dmcm_common::bus::Qos;
use dmcm_common::schema::{ContextVectors, F32Array, ModelCheckpoint, Task, TaskContexts, TaskView};
use dmcm_common::topics::Plane;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, PoisonError, RwLock};

pub const CONTEXTS: Output<TaskContexts> = Output::new("contexts", Plane::Data, Qos::Reliable { depth: 64 });

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ContextExtractorConfig {
    /// Points per adaptation, and as many others to measure its loss (the paper: 700).
    pub points: usize,
    /// Adaptations per task, each from a fresh draw of points (the paper: 3).
    #[serde(default = "default_sets")]
    pub sets: usize,
    /// The model; without it, the newest checkpoint that arrives on the input.
    #[serde(default)]
    pub checkpoint: Option<PathBuf>,
    /// How contexts are adapted: `own_samples` (the paper's: on the task's points alone;
    /// needs no other task) or `chain`.
    #[serde(default)]
    pub extraction: Extraction,
    /// Own samples: sequential rounds over the contexts (the paper's S_adapt: 10).
    #[serde(default = "default_rounds")]
    pub rounds: usize,
    /// Own samples: each context restarts from zero at its turn, the others carried (off:
    /// contexts continue from round to round, and the first one takes up both factors).
    #[serde(default = "default_reset")]
    pub reset_each_round: bool,
    /// DMCM chains: tasks of the chain that leads to each task (default: the model's
    /// warm-up B).
    #[serde(default)]
    pub chain: Option<usize>,
    /// Also extract the other way (if the tasks allow: a chain needs a full grid) and
    /// report its shares and loss beside, under `compared`.
    #[serde(default = "default_compare")]
    pub compare: bool,
    #[serde(default)]
    pub seed: u64,
    /// Where the model adapts: "cpu" (default), "cuda", "cuda:N".
    #[serde(default)]
    pub device: DeviceSetting,
    /// Also write every context as a CSV row here.
    #[serde(default)]
    pub csv: Option<PathBuf>,
    /// Keep the extracted contexts in this file, and publish them from it when a later
    /// run has the same model, settings and tasks (a resumed policy leg does not extract
    /// again); otherwise extract anew and replace it.
    #[serde(default)]
    pub saved: Option<PathBuf>,
}

fn default_sets() -> usize {
    3
}
fn default_compare() -> bool {
    true
}
fn default_rounds() -> usize {
    crate::meta::extract::OWN_SAMPLE_ROUNDS
}
fn default_reset() -> bool {
    true
}

/// What one extraction produced.
struct Extracted {
    messages: Vec<TaskContexts>,
    summary: serde_json::Value,
}

pub struct ContextExtractor {
    cfg: ContextExtractorConfig,
    newest: Option<ModelCheckpoint>,
    /// The arrived tasks (a retained input: a restart gets them back by replay).
    store: SharedStore,
    /// Arrived tasks that could not join the others (other factors or columns).
    refused: u64,
    summary: Option<serde_json::Value>,
}

fn config_err(e: impl std::fmt::Display) -> ActorError {
    ActorError::Config(e.to_string())
}

/// Adapts every arrived task with the checkpoint's model (blocking).
fn extract(cfg: &ContextExtractorConfig, ck: &ModelCheckpoint, store: SharedStore) -> Result<Extracted, ActorError> {
    let (mut learner, trained_on) = Learner::from_checkpoint(ck).map_err(config_err)?;
    learner.to_device(cfg.device.device().map_err(config_err)?);
    let pool = TaskPool::over_tasks(store, cfg.points, learner.normalizer.clone())
        .map_err(|e| ActorError::Config(format!("the arrived tasks: {e}")))?;
    let names = pool.factor_names();
    learner
        .check_fits(&trained_on, &names, pool.dims())
        .map_err(|e| ActorError::Config(format!("the arrived tasks: {e}")))?;
    // As in training: a task's context follows a warm-up's worth of chain.
    let chain = cfg.chain.unwrap_or(learner.cfg.warmup.max(learner.cfg.contexts.len()));
    let at = Rounds { rounds: cfg.rounds.max(1), reset: cfg.reset_each_round, chain };
    let tasks = extract_contexts(&learner, &pool, cfg.sets, cfg.extraction, at, cfg.seed).map_err(config_err)?;
    let groups = &learner.cfg.contexts;
    let factor_sets = learner.cfg.group_factors(&names);
    let shares = |tasks: &[TaskExtraction]| {
        let share = between_group_share(tasks, groups.len(), names.len());
        let losses: Vec<f64> = tasks.iter().flat_map(|t| t.loss.iter().copied()).collect();
        let by_name: BTreeMap<&str, BTreeMap<&str, f64>> = groups
            .iter()
            .zip(&share)
            .map(|(g, row)| (g.name.as_str(), names.iter().map(String::as_str).zip(row.iter().copied()).collect()))
            .collect();
        serde_json::json!({
            "mean_loss": losses.iter().sum::<f64>() / losses.len().max(1) as f64,
            "between_group_share": by_name,
        })
    };
    let other = match cfg.extraction {
        Extraction::OwnSamples => Extraction::Chain,
        Extraction::Chain => Extraction::OwnSamples,
    };
    let compared = (cfg.compare && (other == Extraction::OwnSamples || pool.is_full_grid()))
        .then(|| extract_contexts(&learner, &pool, cfg.sets, other, at, cfg.seed))
        .transpose()
        .map_err(config_err)?
        .map(|t| serde_json::json!({ other.name(): shares(&t) }));
    if let Some(path) = &cfg.csv {
        write_csv(path, &tasks, &pool, &learner).map_err(|e| ActorError::Failed(format!("{}: {e}", path.display())))?;
    }
    let messages = tasks
        .iter()
        .map(|t| {
            let contexts = groups
                .iter()
                .zip(&factor_sets)
                .zip(&t.contexts)
                .map(|((g, fs), sets)| {
                    let flat: Vec<f32> = sets.iter().flatten().copied().collect();
                    Ok(ContextVectors {
                        name: g.name.clone(),
                        factors: fs.iter().map(|&f| names[f].clone()).collect(),
                        sets: F32Array::new(vec![sets.len() as u32, g.dim as u32], &flat)
                            .map_err(|e| ActorError::Failed(e.to_string()))?,
                    })
                })
                .collect::<Result<Vec<_>, ActorError>>()?;
            Ok(TaskContexts {
                task_id: t.task_id.clone(),
                factors: pool.labels(&t.cell).cloned().unwrap_or_default(),
                model: ck.model.clone(),
                model_step: ck.step,
                contexts,
                loss: t.loss.clone(),
            })
        })
        .collect::<Result<Vec<_>, ActorError>>()?;
    let mut summary = serde_json::json!({
        "model": ck.model,
        "model_step": ck.step,
        "tasks": tasks.len(),
        "sets": cfg.sets,
        "extraction": cfg.extraction.name(),
        "compared": compared,
    });
    if let (Some(s), serde_json::Value::Object(own)) = (summary.as_object_mut(), shares(&tasks)) {
        s.extend(own);
    }
    Ok(Extracted { messages, summary })
}

fn write_csv(path: &Path, tasks: &[TaskExtraction], pool: &TaskPool, learner: &Learner) -> std::io::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    let names = pool.factor_names();
    writeln!(f, "task_id,{},set,loss,context,values", names.join(","))?;
    for t in tasks {
        let ids: Vec<&str> = t.cell.iter().enumerate().map(|(i, &v)| pool.values()[i][v.0 as usize].as_str()).collect();
        for (j, sets) in t.contexts.iter().enumerate() {
            for (s, v) in sets.iter().enumerate() {
                let values: Vec<String> = v.iter().map(|x| format!("{x:.5}")).collect();
                let name = &learner.cfg.contexts[j].name;
                writeln!(f, "{},{},{s},{:.6},{name},{}", t.task_id, ids.join(","), t.loss[s], values.join(" "))?;
            }
        }
    }
    f.flush()
}

/// What a saved file must have been made from to stand for this run's extraction.
fn saved_key(cfg: &ContextExtractorConfig, ck: &ModelCheckpoint, store: &SharedStore) -> SavedKey {
    let mut tasks: Vec<String> =
        store.read().unwrap_or_else(PoisonError::into_inner).tasks().iter().map(|t| t.id.clone()).collect();
    tasks.sort_unstable();
    SavedKey {
        model: ck.model.clone(),
        model_step: ck.step,
        weights_crc: SavedKey::weights_crc(ck),
        points: cfg.points,
        sets: cfg.sets,
        extraction: format!("{}{}", cfg.extraction.name(), if cfg.compare { "+compared" } else { "" }),
        rounds: cfg.rounds.max(1),
        reset_each_round: cfg.reset_each_round,
        chain: cfg.chain,
        seed: cfg.seed,
        tasks,
    }
}

impl ContextExtractor {
    /// The saved contexts if they stand for this run, else a fresh extraction (saved
    /// where asked).
    async fn extracted(&self, ck: ModelCheckpoint) -> Result<Extracted, ActorError> {
        let (cfg, store) = (self.cfg.clone(), self.store.clone());
        let Some(path) = cfg.saved.clone() else {
            return run_blocking(move || extract(&cfg, &ck, store)).await?;
        };
        let key = saved_key(&cfg, &ck, &store);
        match saved_contexts::read(&path, &key) {
            Ok((messages, mut summary)) => {
                tracing::info!(actor = "context_extractor", file = %path.display(), "contexts read back, not extracted");
                if let Some(s) = summary.as_object_mut() {
                    s.insert("from_saved".into(), path.display().to_string().into());
                }
                return Ok(Extracted { messages, summary });
            }
            Err(why) => tracing::info!(actor = "context_extractor", file = %path.display(), ?why, "extracting"),
        }
        let done = run_blocking(move || extract(&cfg, &ck, store)).await??;
        saved_contexts::write(&path, &key, &done.messages, &done.summary)
            .map_err(|e| ActorError::Failed(format!("saved {}: {e}", path.display())))?;
        Ok(done)
    }

    async fn run(&mut self, ck: ModelCheckpoint, out: &Outputs) -> Result<(), ActorError> {
        let done = self.extracted(ck).await?;
        for m in &done.messages {
            out.send(&CONTEXTS, m).await?;
        }
        tracing::info!(actor = "context_extractor", summary = %done.summary, "contexts extracted");
        self.summary = Some(done.summary);
        Ok(())
    }
}

impl Actor for ContextExtractor {
    type Config = ContextExtractorConfig;
    type State = ();
    const KIND: &'static str = "context_extractor";

    fn outputs(_cfg: &Self::Config) -> Vec<OutputSpec> {
        vec![CONTEXTS.spec()]
    }

    fn inputs(_cfg: &Self::Config) -> Vec<InputPort> {
        vec![Input::<ModelCheckpoint>::port(), Input::<Task>::retained()]
    }

    fn new(cfg: &Self::Config, _ctx: &Ctx) -> Result<Self, ActorError> {
        if cfg.points == 0 || cfg.sets == 0 {
            return Err(ActorError::Config("context_extractor: points and sets must be at least 1".into()));
        }
        cfg.device.device().map_err(|e| ActorError::Config(format!("context_extractor: {e}")))?;
        let newest = cfg.checkpoint.as_deref().map(read_checkpoint).transpose()?;
        let store = Arc::new(RwLock::new(TaskStore::new(cfg.points)));
        Ok(Self { cfg: cfg.clone(), newest, store, refused: 0, summary: None })
    }

    async fn handle(&mut self, msg: Inbound<'_>, _out: &Outputs) -> Result<(), ActorError> {
        if msg.envelope.is::<Task>() {
            let task: TaskView = msg.envelope.decode_view::<Task, TaskView>()?;
            let mut store = self.store.write().unwrap_or_else(PoisonError::into_inner);
            if let Err(e) = store.add_view(&task) {
                self.refused += 1;
                tracing::warn!(actor = "context_extractor", task = %task.task_id, error = %e, "task refused");
            }
            return Ok(());
        }
        let ck: ModelCheckpoint = msg.decode()?;
        if self.newest.as_ref().is_none_or(|n| ck.step >= n.step) {
            self.newest = Some(ck);
        }
        Ok(())
    }

    async fn finish(&mut self, out: &Outputs) -> Result<serde_json::Value, ActorError> {
        if self.summary.is_none() {
            let ck = self.newest.clone().ok_or_else(|| {
                ActorError::Config("no model: no `checkpoint` file is set and none arrived on the input".into())
            })?;
            self.run(ck, out).await?;
        }
        let mut summary = self.summary.clone().unwrap_or_default();
        if let Some(s) = summary.as_object_mut() {
            s.insert("refused_tasks".into(), self.refused.into());
        }
        Ok(summary)
    }
}
