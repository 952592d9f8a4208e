//! `dmcm doctor`: are libtorch and libmujoco found and working here.

use super::output::print;
use anyhow::Result;
use clap::Args;

#[derive(Args)]
pub struct DoctorArgs {
    #[arg(long)]
    json: bool,
}

pub fn doctor(a: DoctorArgs) -> Result<()> {
    let d = dmcm::doctor::run()?;
    print(a.json, &d, || {
        format!(
            "libtorch: ok (cuda {} with {} devices, {} threads; d/dx x^3 = {}, d2/dx2 = {} at x = 2)\n\
             libmujoco {}: ok (ball at {:.3} m after 0.2 s of free fall from 1 m)",
            d.libtorch.cuda_available,
            d.libtorch.cuda_devices,
            d.libtorch.threads,
            d.libtorch.first_order,
            d.libtorch.second_order,
            d.mujoco.version,
            d.mujoco.ball_height_after_0_2_s
        )
    })
}
