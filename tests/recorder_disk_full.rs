//! The recorder's disk fills: `dmcm record` stops with a clear error, and the MCAP it
//! wrote so far stays readable (`dmcm inspect` counts its messages up to the cut).
//!
//! A full disk is played by the kernel's file-size limit (RLIMIT_FSIZE, with SIGXFSZ
//! ignored): past 4 MB every write fails, as on a full disk (EFBIG instead of ENOSPC),
//! without needing a small filesystem.

mod support;
use dmcm_common::bus::{Bus, Qos};
use dmcm_common::codec;
use std::os::unix::process::CommandExt;
use std::time::{Duration, Instant};
use support::*;

const LIMIT_BYTES: u64 = 4 << 20;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_disk_stops_the_recorder_with_a_clear_error_and_keeps_its_file_readable() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let _router = Proc::spawn(dmcm().args(["router", "--listen", &endpoint]));
    wait_for_port(port, Duration::from_secs(20));
    let out = dir.path().join("rec.mcap");
    let mut cmd = dmcm();
    cmd.args(["record", "--out", out.to_str().unwrap(), "--key", "dmcm/disk/**", "--mode", "client"]).args([
        "--connect",
        &endpoint,
        "--json",
    ]);
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            let limit = libc::rlimit { rlim_cur: LIMIT_BYTES, rlim_max: LIMIT_BYTES };
            libc::setrlimit(libc::RLIMIT_FSIZE, &limit);
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            Ok(())
        });
    }
    let mut recorder = Proc::spawn(&mut cmd);

    let bus = zenoh_client(&endpoint).await;
    let publisher = bus.publisher("dmcm/disk/data/load_source/src/task/v1", Qos::TASKS).await.unwrap();
    let cfg = dmcm_actors::load_source::LoadSourceConfig {
        tasks: 1,
        samples: 250,
        input_dim: 45,
        target_dim: 33,
        seed: 0,
        rate_per_s: None,
    };
    // Tasks until the recorder gives up (about 78 KB each; the limit holds about fifty).
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut seq = 0u64;
    let status = loop {
        if let Some(status) = recorder.0.as_mut().unwrap().try_wait().unwrap() {
            break status;
        }
        assert!(Instant::now() < deadline, "the recorder kept going past its disk");
        let task = dmcm_actors::load_source::synthetic_task(&cfg, seq).unwrap();
        publisher.put(codec::encode(&task, "src", seq, 0).unwrap()).await.unwrap();
        seq += 1;
        tokio::time::sleep(Duration::from_millis(10)).await;
    };
    bus.close().await.unwrap();
    let output = recorder.0.take().unwrap().wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!status.success(), "a recorder whose disk is full must fail");
    assert!(stderr.contains("stopped (a full disk or a file that cannot grow?)"), "{stderr}");
    assert!(stderr.contains("File too large"), "the OS error is named: {stderr}");
    let size = std::fs::metadata(&out).unwrap().len();
    assert!(size <= LIMIT_BYTES, "{size}");

    let inspected =
        json(&Proc::spawn(dmcm().args(["inspect", out.to_str().unwrap(), "--json"])).finish(Duration::from_secs(30)));
    let tasks = inspected["tasks"].as_u64().unwrap();
    assert!(tasks > 3 && tasks < seq, "tasks before the cut are readable: {tasks} of {seq} sent; {inspected}");
    assert!(inspected["truncated"].is_string(), "the cut is reported: {inspected}");
    assert_eq!(inspected["channels"][0]["messages"].as_u64(), Some(tasks));
    eprintln!("{tasks} of {seq} tasks readable after the cut at {size} bytes: {}", inspected["truncated"]);
}
