//! The set-up's promise: after `make setup`, plain cargo-built binaries find libtorch and
//! libmujoco (rpath into .deps/) and both work: a second-order gradient and a MuJoCo step.

mod support;
use std::time::Duration;
use support::*;

#[test]
fn libtorch_and_libmujoco_load_and_work() {
    let d = json(&Proc::spawn(dmcm().args(["doctor", "--json"])).finish(Duration::from_secs(120)));
    assert_eq!(d["libtorch"]["first_order"], 12.0, "{d}");
    assert_eq!(d["libtorch"]["second_order"], 12.0, "{d}");
    assert_eq!(d["mujoco"]["version"], "3.17.0");
    let z = d["mujoco"]["ball_height_after_0_2_s"].as_f64().unwrap();
    assert!((z - (1.0 - 0.5 * 9.81 * 0.2 * 0.2)).abs() < 0.01, "{z}");
}
