//! What every command prints: one JSON object with `--json`, text otherwise.

use anyhow::Result;
use dmcm::runner::RunReport;
use std::time::Duration;

pub fn print(json: bool, value: &impl serde::Serialize, text: impl FnOnce() -> String) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(value)?);
    } else {
        println!("{}", text());
    }
    Ok(())
}

pub fn spinner(msg: &str) -> indicatif::ProgressBar {
    let pb = indicatif::ProgressBar::new_spinner();
    pb.set_message(msg.to_string());
    pb.enable_steady_tick(Duration::from_millis(200));
    pb
}

pub fn report_text(r: &RunReport) -> String {
    let mut s = format!("run {} on the {} bus: {:.2} s\n", r.run, r.bus, r.seconds);
    for (name, a) in &r.actors {
        s += &format!(
            "  {name} ({}): received {} rejected {} gaps {} duplicates {} restarts {}\n    {}\n",
            a.kind, a.received, a.rejected, a.gaps, a.duplicates, a.restarts, a.summary
        );
    }
    s
}
