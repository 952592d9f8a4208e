//! A PPO learner's training between two metrics windows: the iterations' statistics
//! summed into one curve row, the best policy kept, and at the window's end the
//! checkpoints and the training state written, so that a run stopped early leaves them.
//! The same whether the learner steps its own worlds or rollout workers step them.

use crate::meta::params::to_safetensors;
use crate::ppo::state::NamedTensor;
use crate::ppo::{Go1Env, IterationStats, PolicySettings, Ppo};
use crate::ppo_curve::CurveRow;
use crate::ppo_learner::PpoLearnerConfig;
use crate::ppo_resume;
use dmcm_common::actor::ActorError;
use dmcm_common::schema::ModelCheckpoint;
use std::time::Instant;

/// The best metrics window so far: its last iteration, mean episode return, and the
/// weights at its end.
pub(crate) struct Best {
    pub iteration: u64,
    pub episode_return: f64,
    pub variables: Vec<(String, tch::Tensor)>,
}

/// The iterations of the window in progress, summed.
#[derive(Default)]
pub(crate) struct Window {
    iterations: u64,
    reward: f64,
    /// (mean, episodes) per iteration that ended any.
    returns: Vec<(f64, u64)>,
    lengths: Vec<(f64, u64)>,
    episodes: u64,
    falls: u64,
    tracking_sq: f64,
    tracking_n: u64,
}

/// Counts over the whole training (for the summary of a learner without worlds).
#[derive(Clone, Copy, Default)]
pub(crate) struct Totals {
    pub env_steps: u64,
    pub episodes: u64,
    pub falls: u64,
    pub tracking_sq: f64,
    pub tracking_n: u64,
}

pub(crate) struct Training {
    pub ppo: Ppo,
    /// The learner's own worlds; none when rollout workers step them.
    pub env: Option<Go1Env>,
    pub obs_dim: usize,
    /// The contexts' names and widths (for the checkpoint's settings).
    pub contexts: Vec<(String, usize)>,
    pub first: Option<IterationStats>,
    pub last: Option<IterationStats>,
    pub best: Option<Best>,
    pub window: Window,
    pub totals: Totals,
}

impl Training {
    /// One iteration's statistics (`env_steps`: the steps its rollouts took).
    pub fn record(&mut self, s: IterationStats, env_steps: u64) {
        let w = &mut self.window;
        w.iterations += 1;
        w.reward += s.mean_reward;
        if let (Some(r), Some(l)) = (s.episode_return, s.episode_length) {
            w.returns.push((r, s.episodes));
            w.lengths.push((l, s.episodes));
        }
        w.episodes += s.episodes;
        w.falls += s.falls;
        w.tracking_sq += s.tracking_sq;
        w.tracking_n += s.tracking_n;
        let t = &mut self.totals;
        t.env_steps += env_steps;
        t.episodes += s.episodes;
        t.falls += s.falls;
        t.tracking_sq += s.tracking_sq;
        t.tracking_n += s.tracking_n;
        self.first.get_or_insert_with(|| s.clone());
        self.last = Some(s);
    }

    /// Env steps so far: counted from the rollouts, or (own worlds, where a resumed
    /// training counts the iterations before it too) iterations x horizon x worlds.
    pub fn env_steps(&self, cfg: &PpoLearnerConfig) -> u64 {
        match &self.env {
            Some(e) => self.ppo.iteration * cfg.ppo.horizon as u64 * e.envs_count() as u64,
            None => self.totals.env_steps,
        }
    }

    /// Keeps the weights if this window's mean episode return is the best so far.
    fn keep_if_best(&mut self, window_return: Option<f64>) {
        let Some(mean) = window_return else { return };
        if self.best.as_ref().is_none_or(|b| mean > b.episode_return) {
            let variables = self.ppo.variables().into_iter().map(|(n, v)| (n, v.detach().copy())).collect();
            self.best = Some(Best { iteration: self.ppo.iteration, episode_return: mean, variables });
        }
    }

    /// Ends the window: its curve row, the checkpoints as they stand (the last policy to
    /// `policy_path`, and a snapshot when due; the best to `best_policy_path`) and the
    /// training state.
    pub fn close_window(
        &mut self,
        cfg: &PpoLearnerConfig,
        (started, wall_offset): (Instant, f64),
    ) -> Result<CurveRow, ActorError> {
        let w = std::mem::take(&mut self.window);
        let s = self.last.clone().filter(|_| w.iterations > 0);
        let s = s.ok_or_else(|| ActorError::Failed("an empty metrics window".into()))?;
        let weighted = |v: &[(f64, u64)]| {
            let n: u64 = v.iter().map(|p| p.1).sum();
            (n > 0).then(|| v.iter().map(|&(x, k)| x * k as f64).sum::<f64>() / n as f64)
        };
        let episode_return = weighted(&w.returns);
        self.keep_if_best(episode_return);
        let iteration = self.ppo.iteration;
        if let Some(path) = &cfg.policy_path {
            let latest = self.checkpoint(cfg, iteration, &self.ppo.variables())?;
            write_policy(path, &latest)?;
            if cfg.snapshot_every.is_some_and(|every| every > 0 && iteration.is_multiple_of(every)) {
                let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
                write_policy(&path.with_file_name(format!("{stem}-{iteration}.ckpt")), &latest)?;
            }
        }
        if let (Some(path), Some(b)) = (&cfg.best_policy_path, &self.best) {
            if b.iteration == iteration {
                write_policy(path, &self.checkpoint(cfg, b.iteration, &b.variables)?)?;
            }
        }
        let wall_s = wall_offset + started.elapsed().as_secs_f64();
        if let (Some(curve), Some(env), true) = (&cfg.curve_path, &self.env, cfg.env.curriculum) {
            let path = crate::ppo_curve::levels_path(curve);
            crate::ppo_curve::append_levels(&path, iteration, &env.level_counts())
                .map_err(|e| ActorError::Failed(format!("writing {}: {e}", path.display())))?;
        }
        if let Some(path) = &cfg.state_path {
            ppo_resume::save(path, &self.state(wall_s)).map_err(|e| ActorError::Failed(e.to_string()))?;
        }
        Ok(CurveRow {
            iteration: s.iteration,
            env_steps: self.env_steps(cfg),
            wall_s,
            mean_reward: w.reward / w.iterations as f64,
            episode_return,
            episode_length: weighted(&w.lengths),
            episodes: w.episodes,
            falls: w.falls,
            velocity_rmse: (w.tracking_sq / w.tracking_n.max(1) as f64).sqrt(),
            terrain_level: s.terrain_level,
            lr: s.lr,
            kl: s.kl,
            action_std: s.action_std,
        })
    }

    /// A `ppo/go1` checkpoint of these weights, with the settings that built them.
    pub fn checkpoint(
        &self,
        cfg: &PpoLearnerConfig,
        step: u64,
        vars: &[(String, tch::Tensor)],
    ) -> Result<ModelCheckpoint, ActorError> {
        let named: Vec<(String, &tch::Tensor)> = vars.iter().map(|(n, v)| (n.clone(), v)).collect();
        let settings = PolicySettings {
            ppo: cfg.ppo.clone(),
            env: cfg.env.clone(),
            obs_dim: self.obs_dim,
            contexts: self.contexts.clone(),
        };
        let weights = to_safetensors(&named).map_err(|e| ActorError::Failed(e.to_string()))?;
        ModelCheckpoint::with_settings("ppo/go1".into(), step, &settings, weights)
            .map_err(|e| ActorError::Failed(e.to_string()))
    }

    fn state(&self, wall_s: f64) -> ppo_resume::LearnerState {
        ppo_resume::LearnerState {
            ppo: self.ppo.save_state(),
            env: self.env.as_ref().map(Go1Env::save_state),
            best: self.best.as_ref().map(|b| ppo_resume::BestState {
                iteration: b.iteration,
                episode_return: b.episode_return,
                variables: b.variables.iter().map(|(n, v)| NamedTensor::of(n, v)).collect(),
            }),
            first: self.first.clone(),
            last: self.last.clone(),
            wall_s,
        }
    }

    /// Puts a saved state back (`resume`).
    pub fn restore(&mut self, s: &ppo_resume::LearnerState) -> Result<(), ActorError> {
        let bad = |e: String| ActorError::Config(format!("resuming: {e}"));
        self.ppo.restore_state(&s.ppo).map_err(|e| bad(e.to_string()))?;
        match (&mut self.env, &s.env) {
            (Some(env), Some(saved)) => env.restore_state(saved).map_err(|e| bad(e.to_string()))?,
            (None, None) => {}
            _ => return Err(bad("the state's worlds do not match this learner's (own worlds vs workers)".into())),
        }
        self.best = match &s.best {
            Some(b) => {
                let variables = b
                    .variables
                    .iter()
                    .map(|n| n.tensor(tch::Device::Cpu).map(|v| (n.name.clone(), v)))
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(bad)?;
                Some(Best { iteration: b.iteration, episode_return: b.episode_return, variables })
            }
            None => None,
        };
        self.first.clone_from(&s.first);
        self.last.clone_from(&s.last);
        Ok(())
    }
}

pub(crate) fn write_policy(path: &std::path::Path, ck: &ModelCheckpoint) -> Result<(), ActorError> {
    ck.write(path).map_err(|e| ActorError::Failed(format!("writing {}: {e}", path.display())))
}
