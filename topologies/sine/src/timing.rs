//! `dmcm sine timing`: seconds to train 400 meta-steps and to adapt 300 sines in the
//! N-context setting, beside the paper's RTX 3080Ti table, with where the time goes.

use super::report::{f4, Table};
use super::{paper, Opts};
use anyhow::Result;
use dmcm_meta::eval::eval_set;
use dmcm_meta::{presets, Carry, Learner, MetaConfig, Method, SineConfig, SineFamily, SineSampler, TaskSampler};
use std::time::Instant;

const TWO_THREADS: &str = "2 libtorch threads";

fn configs() -> Vec<(&'static str, MetaConfig)> {
    let n = |name: &str| presets::n_context(name, false).expect("known configuration");
    let mut cavia = n("1[A,P,Y]");
    cavia.method = Method::Cavia;
    cavia.warmup = 0;
    vec![
        ("MAML", presets::n_context_baseline(Method::Maml)),
        ("CAVIA", cavia),
        ("DMCM(2)", n("2[A,Y][P]")),
        ("DMCM(3)", n("3[A][Y][P]")),
        ("DMCM(4)", n("4[A1][A2][Y][P]")),
    ]
}

fn family(label: &str) -> SineFamily {
    if label == "DMCM(4)" {
        SineFamily::FourFactor
    } else {
        SineFamily::ThreeFactor
    }
}

pub fn timing(o: &Opts) -> Result<Vec<Table>> {
    let steps = o.steps(400, 40);
    let mut t = Table::new(
        &format!("Timing ({steps} meta-steps, variants {}, scaled to 400; 300 adapted sines; this CPU vs the paper's RTX 3080Ti)", (steps / 4).max(5)),
        &[
            "method",
            "variant",
            "steps",
            "train s",
            "train s per 400",
            "paper train s",
            "speed-up",
            "ms/meta-step",
            "µs/inner step",
            "graph / backward / adam / sampling %",
            "adapt 300 s",
            "paper adapt s",
        ],
    );
    let mut cases: Vec<(&str, &str, MetaConfig)> = vec![];
    for (label, cfg) in configs()
        .into_iter()
        .filter(|(label, _)| o.methods.is_empty() || o.methods.iter().any(|m| m.eq_ignore_ascii_case(label)))
    {
        cases.push((label, "paper fidelity", cfg.clone()));
        if cfg.method == Method::Dmcm {
            cases.push((label, "gradient through carry", MetaConfig { carry: Carry::Differentiable, ..cfg.clone() }));
            cases.push((label, "4 chains side by side", MetaConfig { chains: 4, ..cfg.clone() }));
        } else {
            cases.push((label, TWO_THREADS, cfg.clone()));
        }
    }
    for (label, variant, cfg) in cases {
        // The variants only show where time goes: a quarter of the steps, scaled. The
        // batched methods' per-task weight products are big enough to split over both
        // cores; everything else runs on one libtorch thread (tiny ops lose to threading).
        let steps = if variant == "paper fidelity" || variant == TWO_THREADS { steps } else { (steps / 4).max(5) };
        // Put back at the end of this case, on an error return too.
        let _threads = (variant == TWO_THREADS).then(|| dmcm_meta::IntraOpThreads::set(2));
        let fam = family(label);
        let names: Vec<String> = fam.names().iter().map(|s| s.to_string()).collect();
        let mut samplers: Vec<Box<dyn TaskSampler>> = vec![Box::new(SineSampler::new(SineConfig::new(fam, 10), None))];
        let mut learner = Learner::new(cfg.clone(), &names, (1, 1), 1)?;
        let pb = super::train::progress(steps, &format!("{label} {variant}"));
        let start = Instant::now();
        for _ in 0..steps {
            learner.meta_step(&mut samplers)?;
            pb.inc(1);
        }
        pb.finish_and_clear();
        let train_s = start.elapsed().as_secs_f64();
        let eval = eval_set(fam, 10, 300, 7, None)?;
        let start = Instant::now();
        learner.adapt(&eval.train)?;
        let adapt_s = start.elapsed().as_secs_f64();
        let tm = &learner.timing;
        let per400 = train_s * 400.0 / steps as f64;
        let tasks = if cfg.method == Method::Dmcm { cfg.chains } else { 1 };
        let (paper_train, paper_adapt) =
            paper::TIMING.iter().find(|(m, _, _)| *m == label).map(|&(_, a, b)| (a, b)).unwrap_or((f64::NAN, f64::NAN));
        let torch = tm.forward_s + tm.backward_s + tm.optimizer_s;
        t.row(vec![
            label.into(),
            variant.into(),
            steps.to_string(),
            format!("{train_s:.2}"),
            format!("{per400:.1}"),
            format!("{paper_train:.0}"),
            format!("{:.1}x", paper_train / per400 * tasks as f64),
            format!("{:.2}", 1e3 * train_s / steps as f64),
            format!("{:.1}", 1e6 * train_s / tm.inner_steps.max(1) as f64 / tasks as f64),
            {
                let all = (torch + tm.sampling_s) / 100.0;
                format!(
                    "{:.0} / {:.0} / {:.0} / {:.1}",
                    tm.forward_s / all,
                    tm.backward_s / all,
                    tm.optimizer_s / all,
                    tm.sampling_s / all
                )
            },
            f4(adapt_s),
            format!("{paper_adapt:.2}"),
        ]);
    }
    Ok(vec![t])
}
