//! `dmcm bench bus`: task-message throughput through the in-process bus and through
//! zenoh over TCP loopback between two processes, side by side with a raw zenoh
//! put/receive of the same bytes (the transport's limit), the same path over TLS, and the
//! codec's cost per task.

use dmcm_actors::load_source::{synthetic_task, LoadSourceConfig};
use dmcm_common::bus::{Bus, BusError, InProcessBus, Mode, Qos, Recovery, Security, Tls, ZenohArgs, ZenohBus};
use dmcm_common::codec;
use dmcm_common::schema::Task;
use serde::Serialize;
use std::path::Path;
use std::time::{Duration, Instant};
use zenoh::handlers::FifoChannel;
use zenoh::qos::CongestionControl;

pub const KEY: &str = "dmcm/bench/data/load_source/b0/task/v1";
const ALIVE: &str = "dmcm/bench/alive/sink/s0";
/// Subscriber queue depth, the same for our path and the raw one.
pub const DEPTH: usize = 16;

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("bench sink: {0}")]
    Sink(String),
    #[error(transparent)]
    Actor(#[from] dmcm_common::actor::ActorError),
    #[error(transparent)]
    Codec(#[from] codec::CodecError),
    #[error(transparent)]
    Certs(#[from] crate::certs::CertError),
}

fn zerr(e: zenoh::Error) -> BenchError {
    BenchError::Zenoh(e.to_string())
}

#[derive(Clone, Debug, Serialize)]
pub struct Throughput {
    pub messages: u64,
    pub seconds: f64,
    pub mb_per_s: f64,
    pub messages_per_s: f64,
}

impl Throughput {
    fn new(messages: u64, bytes: u64, seconds: f64) -> Self {
        Self { messages, seconds, mb_per_s: bytes as f64 / 1e6 / seconds, messages_per_s: messages as f64 / seconds }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct BusBench {
    pub task_shape: String,
    pub task_bytes: usize,
    pub encode_us_median: f64,
    pub decode_us_median: f64,
    pub in_process: Throughput,
    /// Our path over zenoh: encode, publish, receive, decode, validate (median of reps),
    /// with recovery on (zenoh-ext's advanced publisher and subscriber, the default).
    pub zenoh: Throughput,
    /// The same path with recovery off (`--no-recovery`: plain zenoh publishers).
    pub zenoh_no_recovery: Throughput,
    /// `zenoh.mb_per_s / zenoh_no_recovery.mb_per_s`: what the recovery cache costs.
    pub recovery_vs_plain: f64,
    /// The same bytes with bare zenoh put and receive.
    pub zenoh_raw: Throughput,
    /// `zenoh.mb_per_s / zenoh_raw.mb_per_s`
    pub zenoh_vs_raw: f64,
    /// Our path over TLS (`tls/` endpoints, certificates made by `dmcm certs`).
    pub zenoh_tls: Throughput,
    /// `zenoh_tls.mb_per_s / zenoh.mb_per_s`
    pub tls_vs_tcp: f64,
    pub reps: usize,
}

/// The middle value of the repetitions (the upper one of an even count).
pub(crate) fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn tasks(distinct: u64) -> Result<Vec<Task>, BenchError> {
    let cfg =
        LoadSourceConfig { tasks: distinct, samples: 2000, input_dim: 45, target_dim: 33, seed: 7, rate_per_s: None };
    Ok((0..distinct).map(|i| synthetic_task(&cfg, i)).collect::<Result<_, _>>()?)
}

/// Decodes a task the way an actor does (decoding checks its arrays against their shapes).
fn receive(bytes: &[u8]) -> Result<usize, BenchError> {
    let (_, task) = codec::decode::<Task>(bytes)?;
    Ok(task.inputs.len() + task.targets.len())
}

pub async fn bench_bus(messages: u64, reps: usize, progress: &indicatif::ProgressBar) -> Result<BusBench, BenchError> {
    let pool = tasks(8)?;
    let one = codec::encode(&pool[0], "b0", 0, 0)?;
    let task_bytes = one.len();

    progress.set_message("codec");
    let (mut enc, mut dec) = (Vec::new(), Vec::new());
    for i in 0..200u64 {
        let t = Instant::now();
        let bytes = codec::encode(&pool[(i % 8) as usize], "b0", i, 0)?;
        enc.push(t.elapsed().as_secs_f64() * 1e6);
        let t = Instant::now();
        receive(&bytes)?;
        dec.push(t.elapsed().as_secs_f64() * 1e6);
    }

    progress.set_message("in-process bus");
    let in_process = in_process(&pool, messages).await?;

    let certs = tempfile::tempdir().map_err(|e| BenchError::Sink(e.to_string()))?;
    crate::certs::make(certs.path(), &["localhost".into()], &[], 1)?;
    let (mut ours, mut raw, mut tls, mut plain) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for rep in 0..reps {
        progress.set_message(format!("zenoh rep {}/{reps}: raw", rep + 1));
        raw.push(over_zenoh(&pool, messages, Route::Raw, None).await?);
        progress.set_message(format!("zenoh rep {}/{reps}: ours", rep + 1));
        ours.push(over_zenoh(&pool, messages, Route::Ours, None).await?);
        progress.set_message(format!("zenoh rep {}/{reps}: ours, recovery off", rep + 1));
        plain.push(over_zenoh(&pool, messages, Route::OursNoRecovery, None).await?);
        progress.set_message(format!("zenoh rep {}/{reps}: ours over TLS", rep + 1));
        tls.push(over_zenoh(&pool, messages, Route::Ours, Some(certs.path())).await?);
    }
    let (zenoh, zenoh_raw, zenoh_tls, zenoh_no_recovery) = (pick(&ours), pick(&raw), pick(&tls), pick(&plain));
    Ok(BusBench {
        task_shape: "2000x45 inputs + 2000x33 targets f32".into(),
        task_bytes,
        encode_us_median: median(enc),
        decode_us_median: median(dec),
        in_process,
        zenoh_vs_raw: zenoh.mb_per_s / zenoh_raw.mb_per_s,
        tls_vs_tcp: zenoh_tls.mb_per_s / zenoh.mb_per_s,
        recovery_vs_plain: zenoh.mb_per_s / zenoh_no_recovery.mb_per_s,
        zenoh_no_recovery,
        zenoh_tls,
        zenoh,
        zenoh_raw,
        reps,
    })
}

/// The repetition of median throughput.
fn pick(runs: &[Throughput]) -> Throughput {
    let m = median(runs.iter().map(|t| t.mb_per_s).collect());
    runs.iter().find(|t| t.mb_per_s == m).cloned().unwrap_or_else(|| runs[0].clone())
}

/// What one throughput run's sender and sink use.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Route {
    /// Bare zenoh put and subscriber, the same bytes.
    Raw,
    /// Our publisher and subscription, recovery on.
    Ours,
    /// Ours with `--no-recovery`.
    OursNoRecovery,
}

/// Our path with recovery on against recovery off, alternating, `reps` times each:
/// (on, off, on / off) at the median.
pub async fn recovery_cost(
    messages: u64,
    reps: usize,
    progress: &indicatif::ProgressBar,
) -> Result<(Throughput, Throughput, f64), BenchError> {
    let pool = tasks(8)?;
    let (mut on, mut off) = (Vec::new(), Vec::new());
    for rep in 0..reps.max(1) {
        progress.set_message(format!("throughput rep {}/{reps}: recovery on", rep + 1));
        on.push(over_zenoh(&pool, messages, Route::Ours, None).await?);
        progress.set_message(format!("throughput rep {}/{reps}: recovery off", rep + 1));
        off.push(over_zenoh(&pool, messages, Route::OursNoRecovery, None).await?);
    }
    let (on, off) = (pick(&on), pick(&off));
    let ratio = on.mb_per_s / off.mb_per_s;
    Ok((on, off, ratio))
}

async fn in_process(pool: &[Task], messages: u64) -> Result<Throughput, BenchError> {
    let bus = InProcessBus::new();
    let mut sub = bus.subscribe(KEY, Qos::Reliable { depth: DEPTH }).await?;
    let publisher = bus.publisher(KEY, Qos::TASKS).await?;
    let pool = pool.to_vec();
    let started = Instant::now();
    let sender = tokio::spawn(async move {
        for i in 0..messages {
            let bytes = codec::encode(&pool[(i % 8) as usize], "b0", i, 0)?;
            publisher.put(bytes).await?;
        }
        Ok::<_, BenchError>(())
    });
    let mut bytes = 0u64;
    for _ in 0..messages {
        let msg = sub.recv().await.ok_or(BusError::Closed)?;
        receive(&msg.payload)?;
        bytes += msg.payload.len() as u64;
    }
    sender.await.map_err(|e| BenchError::Sink(e.to_string()))??;
    Ok(Throughput::new(messages, bytes, started.elapsed().as_secs_f64()))
}

pub(crate) fn free_port() -> Result<u16, BenchError> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").map_err(|e| BenchError::Sink(e.to_string()))?;
    l.local_addr().map(|a| a.port()).map_err(|e| BenchError::Sink(e.to_string()))
}

/// TLS settings of one side of the TLS run: the sink listens with the router certificate.
fn tls(certs: Option<&Path>, listens: bool) -> Security {
    let tls = certs.map(|d| Tls {
        ca: d.join("ca.pem"),
        cert: listens.then(|| d.join("router.pem")),
        key: listens.then(|| d.join("router-key.pem")),
        mutual: false,
    });
    Security { tls, ..Security::default() }
}

/// One run: a child `dmcm bench bus-sink` process receives, this one sends; over TLS when
/// `certs` holds the files `dmcm certs` makes.
async fn over_zenoh(
    pool: &[Task],
    messages: u64,
    route: Route,
    certs: Option<&Path>,
) -> Result<Throughput, BenchError> {
    let port = free_port()?;
    let scheme = if certs.is_some() { "tls" } else { "tcp" };
    let (listen, endpoint) = (format!("{scheme}/127.0.0.1:{port}"), format!("{scheme}/localhost:{port}"));
    let exe = std::env::current_exe().map_err(|e| BenchError::Sink(e.to_string()))?;
    let certs_arg: Vec<String> = certs.map(|d| vec!["--tls-dir".into(), d.display().to_string()]).unwrap_or_default();
    let child = tokio::process::Command::new(exe)
        .args(["bench", "bus-sink", "--listen", &listen, "--messages", &messages.to_string()])
        .args(match route {
            Route::Raw => vec!["--raw"],
            Route::Ours => vec![],
            Route::OursNoRecovery => vec!["--no-recovery"],
        })
        .args(certs_arg)
        .stdout(std::process::Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .map_err(|e| BenchError::Sink(format!("spawning the sink: {e}")))?;
    let args = ZenohArgs {
        mode: Some(Mode::Peer),
        connect: vec![endpoint],
        // A peer listens on every interface unless told otherwise.
        listen: vec!["tcp/127.0.0.1:0".into()],
        security: tls(certs, false),
        recovery: if route == Route::OursNoRecovery { Recovery::off() } else { Recovery::default() },
        ..ZenohArgs::default()
    };
    let bus = ZenohBus::open(&args).await?;
    let deadline = Instant::now() + Duration::from_secs(30);
    while bus.alive(ALIVE).await?.is_empty() {
        if Instant::now() > deadline {
            return Err(BenchError::Sink("the sink did not come up in 30 s".into()));
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    if route != Route::Raw {
        let publisher = bus.publisher(KEY, Qos::TASKS).await?;
        for i in 0..messages {
            publisher.put(codec::encode(&pool[(i % 8) as usize], "b0", i, 0)?).await?;
        }
    } else {
        let encoded: Vec<Vec<u8>> = pool.iter().map(|t| codec::encode(t, "b0", 0, 0)).collect::<Result<_, _>>()?;
        let publisher =
            bus.session().declare_publisher(KEY).congestion_control(CongestionControl::Block).await.map_err(zerr)?;
        for i in 0..messages {
            publisher.put(encoded[(i % 8) as usize].clone()).await.map_err(zerr)?;
        }
    }
    let out = child.wait_with_output().await.map_err(|e| BenchError::Sink(e.to_string()))?;
    bus.close().await?;
    let text = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value =
        serde_json::from_str(text.trim()).map_err(|e| BenchError::Sink(format!("{e}: {text}")))?;
    let get = |k: &str| v.get(k).and_then(|x| x.as_f64()).ok_or_else(|| BenchError::Sink(format!("no {k} in {text}")));
    Ok(Throughput::new(get("messages")? as u64, get("bytes")? as u64, get("seconds")?))
}

/// The receiving half, run as its own process: counts `messages` messages and prints
/// `{messages, bytes, seconds}` timed from the first message to the last.
pub async fn bus_sink(
    listen: &str,
    messages: u64,
    raw: bool,
    recovery: bool,
    certs: Option<&Path>,
) -> Result<serde_json::Value, BenchError> {
    let args = ZenohArgs {
        mode: Some(Mode::Peer),
        listen: vec![listen.to_string()],
        security: tls(certs, true),
        recovery: if recovery { Recovery::default() } else { Recovery::off() },
        ..ZenohArgs::default()
    };
    let bus = ZenohBus::open(&args).await?;
    let (mut bytes, mut first) = (0u64, None);
    if raw {
        let sub = bus.session().declare_subscriber(KEY).with(FifoChannel::new(DEPTH)).await.map_err(zerr)?;
        let _alive = bus.declare_alive(ALIVE).await?;
        for _ in 0..messages {
            let sample = sub.recv_async().await.map_err(zerr)?;
            first.get_or_insert_with(Instant::now);
            bytes += sample.payload().to_bytes().len() as u64;
        }
    } else {
        let mut sub = bus.subscribe(KEY, Qos::Reliable { depth: DEPTH }).await?;
        let _alive = bus.declare_alive(ALIVE).await?;
        for _ in 0..messages {
            let msg = sub.recv().await.ok_or(BusError::Closed)?;
            first.get_or_insert_with(Instant::now);
            receive(&msg.payload)?;
            bytes += msg.payload.len() as u64;
        }
    }
    // The first message's time is excluded: count the rest over first -> last.
    let seconds = first.map(|t| t.elapsed().as_secs_f64()).unwrap_or(0.0);
    let per = bytes as f64 / messages.max(1) as f64;
    Ok(
        serde_json::json!({ "messages": messages - 1, "bytes": (per * (messages - 1) as f64) as u64, "seconds": seconds }),
    )
}
