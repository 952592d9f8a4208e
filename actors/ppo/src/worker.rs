//! A rollout worker: worlds of its own, stepped with the latest policy the learner sent.
//! It builds its networks from the first weights' settings and copies each later version
//! in; every rollout is stamped with the version that acted.

use crate::algo::{PolicySettings, PpoError};
use crate::env::VecEnv;
use crate::nets::Nets;
use crate::rollout::{collect, Acting, Rollout};
use dmcm_schema::ModelCheckpoint;
use tch::Device;

pub struct RolloutWorker<E: VecEnv> {
    env: E,
    seed: u64,
    /// Built from the first weights received.
    policy: Option<(PolicySettings, Nets, Acting)>,
    version: Option<u64>,
}

impl<E: VecEnv> RolloutWorker<E> {
    /// `seed` draws the action noise (a worker with the learner's seed and the learner's
    /// worlds acts exactly as the learner would on its own).
    pub fn new(env: E, seed: u64) -> RolloutWorker<E> {
        RolloutWorker { env, seed, policy: None, version: None }
    }

    /// The policy version it acts with (none before the first weights).
    pub fn version(&self) -> Option<u64> {
        self.version
    }

    pub fn env(&self) -> &E {
        &self.env
    }

    /// Takes policy `version` from a `ppo/go1` checkpoint of the learner's networks.
    pub fn load(&mut self, version: u64, ck: &ModelCheckpoint) -> Result<(), PpoError> {
        let bad = PpoError::Weights;
        let settings: PolicySettings = ck.settings().map_err(|e| bad(format!("settings: {e}")))?;
        if settings.obs_dim != self.env.obs_dim() {
            return Err(bad(format!(
                "the policy reads {} observation values, this worker's worlds give {} (other contexts?)",
                settings.obs_dim,
                self.env.obs_dim()
            )));
        }
        if self
            .policy
            .as_ref()
            .is_some_and(|(s, _, _)| s.ppo.hidden != settings.ppo.hidden || s.ppo.estimator != settings.ppo.estimator)
        {
            return Err(bad("the policy's layer widths or estimator changed between versions".into()));
        }
        if self.policy.is_none() {
            let (o, a) = (settings.obs_dim as i64, self.env.act_dim() as i64);
            let p = &settings.ppo;
            if let Some(e) = &p.estimator {
                e.check(o).map_err(|e| bad(format!("settings: {e}")))?;
            }
            let nets = Nets::with_estimator(Device::Cpu, &p.hidden, o, a, p.init_std, p.seed, p.estimator.as_ref());
            let acting = Acting::start(&mut self.env, self.seed, Device::Cpu);
            self.policy = Some((settings.clone(), nets, acting));
        }
        let (current, nets, _) = self.policy.as_mut().ok_or_else(|| bad("no networks".into()))?;
        let names = nets.names();
        let tensors = dmcm_meta::params::from_safetensors(&ck.safetensors, &names).map_err(|e| bad(e.to_string()))?;
        nets.load(&names.into_iter().zip(tensors).collect::<Vec<_>>()).map_err(bad)?;
        *current = settings;
        self.version = Some(version);
        Ok(())
    }

    /// One rollout of the settings' horizon with the current version.
    pub fn collect(&mut self) -> Result<Rollout, PpoError> {
        let Some((settings, nets, acting)) = self.policy.as_mut() else {
            return Err(PpoError::Weights("no policy received yet".into()));
        };
        Ok(collect(nets, acting, &mut self.env, settings.ppo.horizon, settings.ppo.gamma))
    }
}
