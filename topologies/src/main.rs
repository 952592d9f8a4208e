//! `dmcm`: run a topology in one process, one actor of it over zenoh, a zenoh router,
//! record / replay / inspect MCAP streams, experiments and benchmarks (see `cli/`).

mod cli;

use anyhow::Result;
use clap::Parser;
use tracing_subscriber::EnvFilter;

// Tasks are 600 kB buffers allocated and freed at kHz rates on several threads; glibc's
// allocator hands them back to the kernel and page-faults them in again every time.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[tokio::main]
async fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info,zenoh=warn")))
        .with_writer(std::io::stderr)
        .init();
    cli::Cli::parse().command.run().await
}
