//! Prints one climbing trial step by step (trunk position, its height over the ground,
//! tilt, the feet's heights, leg collisions): to see where and how a policy stops or
//! falls at a riser.
//!   cargo run --release -p dmcm-ppo --example climb_probe -- <policy.ckpt> <condition> [trial] [every]
use dmcm_ppo::policy_eval::{condition_named, Controller, Episode, TrainedPolicy};
use dmcm_schema::ModelCheckpoint;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let (policy, cond) = (&args[1], &args[2]);
    let trial: usize = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(0);
    let every: u64 = args.get(4).map(|s| s.parse()).transpose()?.unwrap_or(10);
    let ck = ModelCheckpoint::read(std::path::Path::new(policy))?;
    let mut ctl: Box<dyn Controller> = Box::new(TrainedPolicy::from_checkpoint(&ck)?);
    let c = condition_named(cond)?;
    let mut e = Episode::start(&c, ctl.as_mut(), trial, 1000, 0, false)?;
    println!("step      x      y  ground  clear   grav_z  feet(FR FL RR RL)            legs");
    loop {
        let k = e.steps_taken();
        if k % every == 0 {
            let w = e.world_mut();
            let f = w.foot_heights();
            let p = w.base_position();
            let g = w.terrain.height_at(p[0], p[1]);
            println!(
                "{k:4} {:6.3} {:6.3} {:6.3} {:6.3} {:7.3}  {:5.3} {:5.3} {:5.3} {:5.3}  {}",
                p[0],
                p[1],
                g,
                p[2] - g,
                w.state().gravity[2],
                f[0],
                f[1],
                f[2],
                f[3],
                w.leg_collisions()
            );
        }
        if !e.step(ctl.as_mut())? {
            break;
        }
    }
    let fell = e.fell();
    let t = e.end();
    println!("fell {fell} lived {}", t.lived());
    Ok(())
}
