//! The joint PD controller with its action delay: tau = strength (Kp (q_des - q) - Kd
//! qdot), clipped to the torque limit (the motor strength as legged_gym applies it), at every physics step, with q_des as commanded `delay` physics
//! steps earlier.

use std::collections::VecDeque;

#[derive(Clone, Debug)]
pub struct Pd {
    pub kp: f64,
    pub kd: f64,
    pub limit: f64,
    /// Scale on the PD torque before the clip (1: a nominal motor).
    pub strength: f64,
    /// Targets commanded at the last `delay` physics steps (oldest first).
    pending: VecDeque<[f64; 12]>,
    delay: usize,
}

impl Pd {
    pub fn new(kp: f64, kd: f64, limit: f64, delay: usize, initial: [f64; 12]) -> Pd {
        let mut pd = Pd { kp, kd, limit, strength: 1.0, pending: VecDeque::with_capacity(delay + 1), delay };
        pd.reset(initial);
        pd
    }

    /// Forgets past commands: the delay line holds `initial`.
    pub fn reset(&mut self, initial: [f64; 12]) {
        self.pending.clear();
        self.pending.extend(std::iter::repeat_n(initial, self.delay));
    }

    /// The targets in the delay line, oldest first (for saving a world's state).
    pub fn pending(&self) -> Vec<[f64; 12]> {
        self.pending.iter().copied().collect()
    }

    /// Puts a saved delay line back; it must be as long as the delay.
    pub fn set_pending(&mut self, pending: &[[f64; 12]]) -> Result<(), usize> {
        if pending.len() != self.delay {
            return Err(pending.len());
        }
        self.pending.clear();
        self.pending.extend(pending.iter().copied());
        Ok(())
    }

    pub fn delay_steps(&self) -> usize {
        self.delay
    }

    /// The target applied now when `commanded` is the newest command.
    pub fn applied(&mut self, commanded: &[f64; 12]) -> [f64; 12] {
        self.pending.push_back(*commanded);
        self.pending.pop_front().unwrap_or(*commanded)
    }

    /// Joint torques for this physics step.
    pub fn torque(&mut self, commanded: &[f64; 12], q: &[f64; 12], qd: &[f64; 12]) -> [f64; 12] {
        let target = self.applied(commanded);
        let mut tau = [0.0; 12];
        for j in 0..12 {
            tau[j] = (self.strength * (self.kp * (target[j] - q[j]) - self.kd * qd[j])).clamp(-self.limit, self.limit);
        }
        tau
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_delay_of_d_steps_applies_the_target_d_steps_later() {
        let mut pd = Pd::new(20.0, 0.5, 30.0, 3, [0.0; 12]);
        let applied: Vec<f64> = (1..=6).map(|k| pd.applied(&[k as f64; 12])[0]).collect();
        assert_eq!(applied, vec![0.0, 0.0, 0.0, 1.0, 2.0, 3.0]);
        let mut none = Pd::new(20.0, 0.5, 30.0, 0, [0.0; 12]);
        assert_eq!(none.applied(&[7.0; 12])[0], 7.0);
    }

    #[test]
    fn torques_are_pd_and_clipped() {
        let mut pd = Pd::new(20.0, 0.5, 10.0, 0, [0.0; 12]);
        let mut q = [0.0; 12];
        q[1] = 0.1;
        let mut qd = [0.0; 12];
        qd[2] = 2.0;
        let tau = pd.torque(&[0.0, 0.0, 0.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], &q, &qd);
        assert!((tau[1] + 2.0).abs() < 1e-12 && (tau[2] + 1.0).abs() < 1e-12);
        assert_eq!(tau[3], 10.0, "clipped at the limit");
    }
}
