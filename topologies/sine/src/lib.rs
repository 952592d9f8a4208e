//! `dmcm sine <experiment>`: the paper's sine-regression results from our own runs,
//! each printed beside the paper's figure and written as CSV and PNG under `--out`.

pub mod experiments;
pub mod paper;
pub mod plot;
pub mod report;
pub mod resume;
pub mod timing;
pub mod train;

use clap::{Args, Subcommand};
use std::path::PathBuf;

#[derive(Subcommand, Clone, Debug)]
pub enum Experiment {
    /// Loss vs meta-steps for MAML, ANIL, CAVIA, DMCM, full range and a 40 % range (Fig. 3).
    Curves(Opts),
    /// Average loss at 2000 and 4000 meta-steps over random exclusion patterns (Fig. 4).
    Ood(Opts),
    /// Zero-shot recombination table and prediction plots (Fig. 5), two and three contexts.
    ZeroShot(Opts),
    /// Clean / 10 % / 20 % mislabeled tasks for DMCM and CAVIA.
    Mislabeled(Opts),
    /// 1 to 4 contexts on the three-factor sine, full range and OOD; recombination loop on/off.
    NContext(Opts),
    /// Two contexts `[A, P][Y]` with 1 to 6 parameters each on the three-factor sine:
    /// training curves (the paper's context-size figure).
    ContextSize(Opts),
    /// Zero-shot recombination of a trained model (`--checkpoint`, as `zero-shot` saves
    /// it) against the number of test-time rounds (`--rounds`).
    ZeroShotRounds(Opts),
    /// DMCM with and without gradients through carried contexts: loss and time.
    Carry(Opts),
    /// Seconds to train 400 meta-steps and adapt 300 sines (N-context setting).
    Timing(Opts),
}

/// Carried contexts, as a flag value.
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub enum CarryArg {
    Detached,
    Differentiable,
}

#[derive(Args, Clone, Debug)]
pub struct Opts {
    /// Output folder for CSV and PNG files.
    #[arg(long, default_value = "out/sine")]
    pub out: PathBuf,
    /// A small version: fewer meta-steps, tasks and patterns.
    #[arg(long)]
    pub quick: bool,
    /// Override the number of meta-steps.
    #[arg(long)]
    pub steps: Option<u64>,
    /// Override the number of exclusion patterns (ood, n-context; for n-context 0 trains
    /// the full range only).
    #[arg(long)]
    pub patterns: Option<usize>,
    /// Override the number of evaluation tasks (default 500, the paper's).
    #[arg(long)]
    pub eval_tasks: Option<usize>,
    /// n-context: only the three-context recombination loop comparison.
    #[arg(long)]
    pub loop_only: bool,
    /// n-context: only this configuration (the paper's name, e.g. `3[A][Y][P]`; repeat the
    /// flag for several: names hold commas), without the recombination-loop comparison
    /// (to split the sweep over processes).
    #[arg(long = "configuration")]
    pub configurations: Vec<String>,
    /// zero-shot: only the setting with this many contexts (2 or 3).
    #[arg(long)]
    pub contexts: Option<usize>,
    /// zero-shot: independent DMCM chains side by side per meta-step (the paper: 1).
    #[arg(long)]
    pub chains: Option<usize>,
    /// curves, ood, mislabeled: only these methods (e.g. `cavia,dmcm`); timing: only
    /// these rows (`maml`, `dmcm(2)`, ...).
    #[arg(long, value_delimiter = ',')]
    pub methods: Vec<String>,
    /// curves, ood: only these numbers of shots (10, 5).
    #[arg(long, value_delimiter = ',')]
    pub shots: Vec<usize>,
    /// Every method trained uses this inner-loop learning rate instead of the paper's
    /// (a deviation: the tables' titles name it).
    #[arg(long)]
    pub inner_lr: Option<f64>,
    /// zero-shot, n-context's loop: carried contexts `detached` or `differentiable`
    /// instead of the preset's (a deviation: the titles name it).
    #[arg(long, value_enum)]
    pub carry: Option<CarryArg>,
    /// zero-shot, n-context's loop: DMCM's chain length N (warm-up included) instead of
    /// the preset's (a deviation).
    #[arg(long)]
    pub chain: Option<usize>,
    /// zero-shot, n-context's loop: the recombination loss's weight in the meta-loss
    /// (the paper adds the two: 1; a deviation).
    #[arg(long)]
    pub recombination_weight: Option<f64>,
    /// zero-shot, n-context: every context joins the network at the input instead of
    /// where the paper puts it (`3[A][Y][P]`: amplitude at hidden layer 1, y-shift at 2;
    /// a deviation, to tell the layout's share of a result).
    #[arg(long)]
    pub contexts_at_input: bool,
    /// ood: only these excluded fractions in percent (40, 60, 80).
    #[arg(long, value_delimiter = ',')]
    pub excluded: Vec<u32>,
    /// DMCM at test time: reset each context before its turn in every round.
    #[arg(long)]
    pub eval_reset: bool,
    /// DMCM at test time: adapt the contexts in this order in every round (context
    /// names, e.g. `phase,amplitude`); zero-shot-rounds: overrides the checkpoint's.
    #[arg(long, value_delimiter = ',')]
    pub eval_order: Vec<String>,
    /// At test time, keep per task the round with the lowest loss on its own points.
    #[arg(long)]
    pub keep_best: bool,
    /// zero-shot-rounds: the trained model to evaluate.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// zero-shot-rounds: the numbers of test-time rounds to compare.
    #[arg(long, value_delimiter = ',', default_value = "1,3,5,10,20")]
    pub rounds: Vec<usize>,
    /// Keep each training's state under `<out>/resume/` as it goes, and continue from it
    /// when the same command runs again (a finished training is not run again): a sweep
    /// longer than a session goes on in the next one. Not for zero-shot, whose measures
    /// along training live outside the model.
    #[arg(long)]
    pub resume: bool,
    /// Print the tables as JSON instead.
    #[arg(long)]
    pub json: bool,
}

impl Opts {
    pub fn steps(&self, full: u64, quick: u64) -> u64 {
        self.steps.unwrap_or(if self.quick { quick } else { full })
    }
    pub fn patterns(&self, full: usize, quick: usize) -> usize {
        self.patterns.unwrap_or(if self.quick { quick } else { full })
    }
    /// Whether `--methods` (empty: all) includes this method.
    pub fn wants(&self, m: dmcm_meta::Method) -> bool {
        self.methods.is_empty() || self.methods.iter().any(|n| n.eq_ignore_ascii_case(m.name()))
    }

    /// Of `all` shot counts, those `--shots` names (empty: all).
    pub fn shots(&self, all: &[usize]) -> Vec<usize> {
        all.iter().copied().filter(|s| self.shots.is_empty() || self.shots.contains(s)).collect()
    }

    /// What a table title adds when a setting deviates from the paper's.
    pub fn deviation(&self) -> String {
        let mut d = String::new();
        if let Some(lr) = self.inner_lr {
            d += &format!("; inner lr {lr}, not the paper's");
        }
        if let Some(c) = self.carry {
            d += &format!("; carry {c:?}").to_lowercase();
        }
        if let Some(n) = self.chain {
            d += &format!("; chain N = {n}");
        }
        if let Some(w) = self.recombination_weight {
            d += &format!("; recombination weight {w}");
        }
        if self.contexts_at_input {
            d += "; every context at the input";
        }
        if !d.is_empty() {
            d += " (deviations)";
        }
        d
    }

    /// `c` with the deviations asked for applied.
    pub fn deviate(&self, mut c: dmcm_meta::MetaConfig) -> dmcm_meta::MetaConfig {
        if let Some(lr) = self.inner_lr {
            c.inner_lr = lr;
        }
        if let Some(carry) = self.carry {
            c.carry = match carry {
                CarryArg::Detached => dmcm_meta::Carry::Detached,
                CarryArg::Differentiable => dmcm_meta::Carry::Differentiable,
            };
        }
        if let Some(n) = self.chain {
            c.tasks_per_step = n;
        }
        if let Some(w) = self.recombination_weight {
            c.recombination_weight = w;
        }
        self.layout(c)
    }

    /// `c` with `--contexts-at-input` applied (the one deviation that also applies to
    /// the N-context configurations).
    pub fn layout(&self, mut c: dmcm_meta::MetaConfig) -> dmcm_meta::MetaConfig {
        if self.contexts_at_input {
            for g in &mut c.contexts {
                g.layer = 0;
            }
        }
        c
    }

    /// The paper's preset for `m`, with `--eval-reset`, `--eval-order`, `--keep-best`
    /// and the deviations (`--inner-lr`, ...) applied.
    pub fn preset(&self, m: dmcm_meta::Method) -> dmcm_meta::MetaConfig {
        let mut c = self.deviate(dmcm_meta::presets::sine(m));
        let dmcm = m == dmcm_meta::Method::Dmcm;
        c.eval_reset = self.eval_reset && dmcm;
        c.eval_keep_best = self.keep_best && m != dmcm_meta::Method::Maml && m != dmcm_meta::Method::Anil;
        if dmcm && !self.eval_order.is_empty() {
            c.eval_order = self.eval_order.clone();
        }
        c
    }

    /// Where the training named `what` keeps its state, with `--resume`.
    pub fn state(&self, what: &str) -> Option<PathBuf> {
        self.resume.then(|| resume::state_path(&self.out.join("resume"), what))
    }

    pub fn eval_tasks(&self) -> usize {
        self.eval_tasks.unwrap_or(if self.quick { 200 } else { dmcm_meta::eval::EVAL_TASKS })
    }
}

/// Where a table's CSV goes: its title up to the first parenthesis, as a file name.
pub fn csv_path(out: &std::path::Path, t: &report::Table) -> PathBuf {
    let name: String = t
        .title
        .chars()
        .take_while(|c| *c != '(')
        .filter_map(|c| {
            if c.is_alphanumeric() {
                Some(c.to_ascii_lowercase())
            } else if c == ' ' {
                Some('_')
            } else {
                None
            }
        })
        .collect();
    out.join(format!("{}.csv", name.trim_matches('_')))
}

/// Writes a table's CSV as it stands, so that the rows of a long run are kept as they
/// come (a run stopped early keeps what it finished).
pub fn keep(o: &Opts, t: &report::Table) -> anyhow::Result<()> {
    std::fs::create_dir_all(&o.out)?;
    t.write_csv(&csv_path(&o.out, t))
}

type ExperimentFn = fn(&Opts) -> anyhow::Result<Vec<report::Table>>;

/// Runs one experiment; returns its tables (already printed unless `--json`).
pub fn run(exp: &Experiment) -> anyhow::Result<Vec<report::Table>> {
    let (opts, f): (&Opts, ExperimentFn) = match exp {
        Experiment::Curves(o) => (o, experiments::curves),
        Experiment::Ood(o) => (o, experiments::ood),
        Experiment::ZeroShot(o) => (o, experiments::zero_shot),
        Experiment::ZeroShotRounds(o) => (o, experiments::zero_shot_rounds),
        Experiment::Mislabeled(o) => (o, experiments::mislabeled),
        Experiment::NContext(o) => (o, experiments::n_context),
        Experiment::ContextSize(o) => (o, experiments::context_size),
        Experiment::Carry(o) => (o, experiments::carry),
        Experiment::Timing(o) => (o, timing::timing),
    };
    std::fs::create_dir_all(&opts.out)?;
    // Tiny tensors: libtorch's intra-op threads cost more than they give.
    let threads = std::env::var("DMCM_TORCH_THREADS").ok().and_then(|v| v.parse().ok()).unwrap_or(1);
    tch::set_num_threads(threads);
    let tables = f(opts)?;
    for t in &tables {
        t.write_csv(&csv_path(&opts.out, t))?;
        if !opts.json {
            t.print();
        }
    }
    if opts.json {
        println!("{}", serde_json::to_string_pretty(&tables)?);
    }
    Ok(tables)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        opts: Opts,
    }

    fn opts(args: &[&str]) -> Opts {
        Cli::try_parse_from(std::iter::once("sine").chain(args.iter().copied())).expect("flags parse").opts
    }

    #[test]
    fn keep_writes_the_rows_so_far_under_the_tables_name() {
        let dir = std::env::temp_dir().join(format!("dmcm-sine-keep-{}", std::process::id()));
        let o = opts(&["--out", dir.to_str().expect("utf-8 path")]);
        let mut t = report::Table::new("Sine OOD (30 patterns)", &["method", "loss"]);
        t.row(vec!["MAML".into(), "0.4".into()]);
        keep(&o, &t).expect("written");
        let path = dir.join("sine_ood.csv");
        assert_eq!(std::fs::read_to_string(&path).expect("kept").lines().count(), 2);
        t.row(vec!["ANIL".into(), "0.2".into()]);
        keep(&o, &t).expect("written again");
        let text = std::fs::read_to_string(&path).expect("kept");
        assert_eq!(text.lines().collect::<Vec<_>>(), ["method,loss", "MAML,0.4", "ANIL,0.2"]);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn n_context_takes_names_with_commas_and_zero_patterns_skips_the_ood_half() {
        let dir = std::env::temp_dir().join(format!("dmcm-sine-ncontext-{}", std::process::id()));
        let args = ["--configuration", "1[A,P,Y]", "--configuration", "2[A][Y]", "--patterns", "0"];
        let o =
            opts(&[&args[..], &["--steps", "2", "--eval-tasks", "4", "--out", dir.to_str().expect("utf-8")]].concat());
        assert_eq!(o.configurations, ["1[A,P,Y]", "2[A][Y]"]);
        let t = experiments::n_context(&o).expect("trained");
        let rows: Vec<(&str, &str)> = t[0].rows.iter().map(|r| (r[0].as_str(), r[2].as_str())).collect();
        assert_eq!(rows, [("1[A,P,Y]", "-"), ("2[A][Y]", "-")]);
        let curves = std::fs::read_to_string(dir.join("n_contexts_along_training.csv")).expect("curves kept");
        // Step 0, 1 and 2 of each configuration's full range; no OOD rows.
        assert_eq!(curves.lines().filter(|l| l.contains(",full,")).count(), 6, "{curves}");
        assert!(!curves.contains(",OOD,"), "{curves}");
        // Each full-range model is kept, with its own contexts, for other test-time readings.
        let ck = dmcm_schema::ModelCheckpoint::read(&dir.join("2_a_y_full.ckpt")).expect("model kept");
        let (l, names) = dmcm_meta::Learner::from_checkpoint(&ck).expect("loads");
        assert_eq!((l.step, names), (2, vec!["A".to_string(), "P".into(), "Y".into()]));
        assert_eq!(l.cfg, dmcm_meta::presets::n_context("2[A][Y]", false).expect("known"));
        let bad = experiments::n_context(&opts(&["--configuration", "3[A][P]"])).expect_err("unknown name");
        assert!(bad.to_string().contains("\"3[A][P]\" is not one of the paper's"), "{bad}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn deviations_change_the_preset_and_are_named() {
        let plain = opts(&[]);
        assert_eq!(plain.deviate(dmcm_meta::presets::zero_shot()), dmcm_meta::presets::zero_shot());
        assert_eq!(plain.deviation(), "");
        let o = opts(&[
            "--carry",
            "detached",
            "--chain",
            "35",
            "--recombination-weight",
            "0.5",
            "--inner-lr",
            "0.01",
            "--contexts-at-input",
        ]);
        let three = dmcm_meta::presets::n_context("3[A][Y][P]", false).expect("known configuration");
        assert_eq!(three.contexts.iter().map(|g| g.layer).collect::<Vec<_>>(), vec![1, 2, 0]);
        let moved = o.layout(three.clone());
        assert_eq!(moved.contexts.iter().map(|g| g.layer).collect::<Vec<_>>(), vec![0, 0, 0]);
        assert_eq!((moved.contexts[0].dim, &moved.contexts[0].factors), (3, &three.contexts[0].factors));
        assert_eq!(plain.layout(three.clone()), three);
        let c = o.deviate(dmcm_meta::presets::zero_shot());
        assert_eq!(c.carry, dmcm_meta::Carry::Detached);
        assert_eq!((c.tasks_per_step, c.recombination_weight, c.inner_lr), (35, 0.5, 0.01));
        let d = o.deviation();
        for part in [
            "inner lr 0.01",
            "carry detached",
            "chain N = 35",
            "recombination weight 0.5",
            "at the input",
            "deviations",
        ] {
            assert!(d.contains(part), "{d:?} lacks {part:?}");
        }
        assert_eq!(opts(&["--shots", "5"]).shots(&[10, 5]), vec![5]);
        assert_eq!(plain.shots(&[10, 5]), vec![10, 5]);
    }
}
