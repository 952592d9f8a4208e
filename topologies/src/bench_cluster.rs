//! `dmcm bench cluster`: 1, 2 and 4 collector processes feeding one consumer and one
//! recorder over a router on this machine, every one a real `dmcm` process: tasks per
//! second at the consumer, bytes per second through the router, CPU seconds per process;
//! and the consumer's ingest limit, measured the same way with synthetic Go1-sized tasks
//! (no simulation) from two load processes.
//!
//! The consumer is the `task_stats` reducer: it decodes and checks every task, as a
//! learner's input does on arrival (`dmcm bench store` times the learner's store itself).

use crate::bench::BenchError;
use serde::Serialize;
use std::io::Read;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// One process's outcome: what it printed, and the CPU it used (from the kernel).
struct ChildRun {
    stdout: String,
    success: bool,
    cpu_s: f64,
}

/// A child process whose CPU time is read by `wait4` when it ends.
struct Running {
    pid: i32,
    stdout: std::thread::JoinHandle<String>,
}

fn sink_err(e: impl std::fmt::Display) -> BenchError {
    BenchError::Sink(e.to_string())
}

fn spawn(exe: &Path, args: &[String]) -> Result<Running, BenchError> {
    let mut child = Command::new(exe)
        .args(args)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .map_err(|e| sink_err(format!("spawning {args:?}: {e}")))?;
    let mut out = child.stdout.take().ok_or_else(|| sink_err("no stdout"))?;
    let stdout = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = out.read_to_string(&mut s);
        s
    });
    // The Child is dropped without waiting: `wait4` below reaps it with its usage.
    Ok(Running { pid: child.id() as i32, stdout })
}

impl Running {
    fn wait(self) -> Result<ChildRun, BenchError> {
        let mut status = 0i32;
        // SAFETY: a plain wait on our own child, with valid pointers.
        let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
        let r = unsafe { libc::wait4(self.pid, &mut status, 0, &mut usage) };
        if r != self.pid {
            return Err(sink_err(format!("wait4({}) failed", self.pid)));
        }
        let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 / 1e6;
        let stdout = self.stdout.join().map_err(|_| sink_err("reading a child's output"))?;
        Ok(ChildRun {
            stdout,
            success: libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0,
            cpu_s: secs(usage.ru_utime) + secs(usage.ru_stime),
        })
    }

    fn interrupt(&self) {
        // SAFETY: a signal to our own child.
        unsafe { libc::kill(self.pid, libc::SIGINT) };
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct ClusterRun {
    pub producers: usize,
    /// What the producers were: `collector` (MuJoCo rollouts) or `load` (synthetic).
    pub producer: String,
    pub tasks: u64,
    pub task_bytes: f64,
    pub seconds: f64,
    pub tasks_per_s: f64,
    /// Task bytes into the router per second; twice that leaves it (consumer and recorder).
    pub router_in_mb_per_s: f64,
    pub cpu_s_producers: Vec<f64>,
    pub cpu_s_consumer: f64,
    pub cpu_s_recorder: f64,
    pub cpu_s_router: f64,
    pub recorded: u64,
}

#[derive(Clone, Debug, Serialize)]
pub struct ClusterBench {
    pub cores: usize,
    pub runs: Vec<ClusterRun>,
    /// Tasks per second with 4 collector processes over that with 1.
    pub scaling_ratio: f64,
    /// Tasks per second the consumer took from 2 synthetic producers (no simulation).
    pub ingest_limit_tasks_per_s: f64,
}

fn topology(run: &str, producers: usize, tasks_each: u32, synthetic: bool, control_steps: u32) -> String {
    let mut t = format!("run = \"{run}\"\nstart_timeout_s = 60\n");
    let mut inputs = Vec::new();
    for i in 0..producers {
        inputs.push(format!("\"p{i}.task\""));
        if synthetic {
            t += &format!(
                "[[actor]]\nname = \"p{i}\"\n[actor.load_source]\ntasks = {tasks_each}\nsamples = 2000\nseed = {i}\n"
            );
        } else {
            // One terrain, `tasks_each * producers` robots, dealt round-robin.
            t += &format!(
                "[[actor]]\nname = \"p{i}\"\n[actor.collector]\nterrains = [0]\nproperty_sets = {}\nworker = {i}\nworkers = {producers}\nthreads = 1\ncontrol_steps = {control_steps}\n",
                tasks_each as usize * producers
            );
        }
    }
    t += &format!("[[actor]]\nname = \"sink\"\ninputs = [{}]\n[actor.task_stats]\n", inputs.join(", "));
    t
}

fn one_run(
    exe: &Path,
    dir: &Path,
    producers: usize,
    tasks_each: u32,
    synthetic: bool,
    control_steps: u32,
) -> Result<ClusterRun, BenchError> {
    let run = format!("bench-cluster-{}{producers}", if synthetic { "load" } else { "collect" });
    let file = dir.join(format!("{run}.toml"));
    std::fs::write(&file, topology(&run, producers, tasks_each, synthetic, control_steps)).map_err(sink_err)?;
    let port = crate::bench::free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    let client = s(&["--mode", "client", "--connect", &endpoint]);
    let router = spawn(exe, &s(&["router", "--listen", &endpoint]))?;
    let deadline = Instant::now() + Duration::from_secs(20);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        if Instant::now() > deadline {
            return Err(sink_err("the router did not come up"));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let rec_path = dir.join(format!("{run}.mcap"));
    let rec_args = [
        s(&["record", "--out", &rec_path.display().to_string(), "--key", &format!("dmcm/{run}/data/**"), "--json"]),
        client.clone(),
    ]
    .concat();
    let recorder = spawn(exe, &rec_args)?;
    // The recorder subscribes within a second on loopback; the consumer's start waits for
    // every producer anyway, and the producers for the consumer.
    std::thread::sleep(Duration::from_millis(1500));
    let actor = |name: &str| {
        let args = [s(&["actor", name, "--topology", &file.display().to_string(), "--json"]), client.clone()].concat();
        spawn(exe, &args)
    };
    let started = Instant::now();
    let sink = actor("sink")?;
    let mut ps = Vec::new();
    for i in 0..producers {
        ps.push(actor(&format!("p{i}"))?);
    }
    let sink = sink.wait()?;
    let seconds = started.elapsed().as_secs_f64();
    let mut cpu_p = Vec::new();
    for p in ps {
        let r = p.wait()?;
        if !r.success {
            return Err(sink_err(format!("a producer of {run} failed")));
        }
        cpu_p.push(r.cpu_s);
    }
    recorder.interrupt();
    let recorder = recorder.wait()?;
    router.interrupt();
    let router = router.wait()?;
    if !sink.success {
        return Err(sink_err(format!("the consumer of {run} failed: {}", sink.stdout)));
    }
    let report: serde_json::Value = serde_json::from_str(sink.stdout.trim()).map_err(sink_err)?;
    let summary = &report["actors"]["sink"]["summary"];
    let tasks = summary["tasks"].as_u64().unwrap_or(0);
    let rec: serde_json::Value = serde_json::from_str(recorder.stdout.trim()).map_err(sink_err)?;
    let bytes = rec["bytes"].as_f64().unwrap_or(0.0);
    let recorded = rec["messages"].as_u64().unwrap_or(0);
    std::fs::remove_file(&rec_path).ok();
    Ok(ClusterRun {
        producers,
        producer: if synthetic { "load" } else { "collector" }.into(),
        tasks,
        task_bytes: bytes / recorded.max(1) as f64,
        seconds,
        tasks_per_s: tasks as f64 / seconds,
        router_in_mb_per_s: bytes / 1e6 / seconds,
        cpu_s_producers: cpu_p,
        cpu_s_consumer: sink.cpu_s,
        cpu_s_recorder: recorder.cpu_s,
        cpu_s_router: router.cpu_s,
        recorded,
    })
}

/// `tasks` tasks in all for each collector count, `control_steps` steps each.
pub fn bench_cluster(
    tasks: u32,
    control_steps: u32,
    progress: &indicatif::ProgressBar,
) -> Result<ClusterBench, BenchError> {
    let exe = std::env::current_exe().map_err(sink_err)?;
    let dir = tempfile::tempdir().map_err(sink_err)?;
    let mut runs = Vec::new();
    for producers in [1usize, 2, 4] {
        progress.set_message(format!("{producers} collector processes"));
        let each = (tasks as usize).div_ceil(producers) as u32;
        runs.push(one_run(&exe, dir.path(), producers, each, false, control_steps)?);
    }
    progress.set_message("ingest limit: 2 synthetic producers");
    let limit = one_run(&exe, dir.path(), 2, 1000, true, control_steps)?;
    let ratio = runs[2].tasks_per_s / runs[0].tasks_per_s;
    let ingest = limit.tasks_per_s;
    runs.push(limit);
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    Ok(ClusterBench { cores, runs, scaling_ratio: ratio, ingest_limit_tasks_per_s: ingest })
}

/// The topology a run writes, small (for tests).
pub fn topology_text(producers: usize, synthetic: bool) -> String {
    topology("t", producers, 3, synthetic, 100)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bench_topology_deals_the_grid_to_every_collector_and_feeds_one_consumer() {
        let t = crate::Topology::parse(Path::new("t.toml"), &topology_text(4, false)).unwrap();
        for i in 0..4 {
            assert!(t.actor(&format!("p{i}")).is_ok());
        }
        assert_eq!(t.actor("sink").unwrap().wiring.inputs.len(), 4, "one consumer of every collector");
        crate::Topology::parse(Path::new("t.toml"), &topology_text(2, true)).unwrap();
    }
}
