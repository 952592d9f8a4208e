//! `dmcm doctor`: proves on this machine that the native libraries the learners and the
//! collectors link are found and work: libtorch (a second-order gradient, as the
//! meta-learner needs) and libmujoco (an MJCF compiled and stepped).

use serde::Serialize;
use tch::{Kind, Tensor};

#[derive(Debug, thiserror::Error)]
pub enum DoctorError {
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    #[error("libtorch: {0}")]
    Grad(String),
    #[error("libmujoco: {0}")]
    Mujoco(String),
}

#[derive(Clone, Debug, Serialize)]
pub struct TorchCheck {
    pub cuda_available: bool,
    pub cuda_devices: i64,
    pub threads: i32,
    /// d/dx x^3 at x = 2 (expected 12)
    pub first_order: f64,
    /// d²/dx² x^3 at x = 2 through `create_graph` (expected 12)
    pub second_order: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct MujocoCheck {
    pub version: String,
    /// Height of a free ball dropped from 1 m after 0.2 s (expected about 0.80 m).
    pub ball_height_after_0_2_s: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Doctor {
    pub libtorch: TorchCheck,
    pub mujoco: MujocoCheck,
}

fn torch() -> Result<TorchCheck, DoctorError> {
    let x = Tensor::from_slice(&[2.0f64]).set_requires_grad(true);
    let y = (&x * &x * &x).sum(Kind::Double);
    let dy = Tensor::run_backward(&[&y], &[&x], true, true);
    let dy = dy.first().ok_or_else(|| DoctorError::Grad("no first-order gradient".into()))?;
    let d2y = Tensor::run_backward(&[&dy.sum(Kind::Double)], &[&x], false, false);
    let d2y = d2y.first().ok_or_else(|| DoctorError::Grad("no second-order gradient".into()))?;
    Ok(TorchCheck {
        cuda_available: tch::Cuda::is_available(),
        cuda_devices: tch::Cuda::device_count(),
        threads: tch::get_num_threads(),
        first_order: f64::try_from(dy)?,
        second_order: f64::try_from(d2y)?,
    })
}

const BALL: &str = r#"<mujoco><option timestep="0.002"/><worldbody>
  <geom type="plane" size="5 5 0.1"/>
  <body pos="0 0 1"><freejoint/><geom type="sphere" size="0.05" mass="1"/></body>
</worldbody></mujoco>"#;

fn mujoco() -> Result<MujocoCheck, DoctorError> {
    let model = mujoco_rs::prelude::MjModel::from_xml_string(BALL).map_err(|e| DoctorError::Mujoco(e.to_string()))?;
    let mut data = mujoco_rs::prelude::MjData::new(&model);
    for _ in 0..100 {
        data.step();
    }
    Ok(MujocoCheck { version: mujoco_rs::mujoco_version().to_string(), ball_height_after_0_2_s: data.qpos()[2] })
}

pub fn run() -> Result<Doctor, DoctorError> {
    Ok(Doctor { libtorch: torch()?, mujoco: mujoco()? })
}
