//! The sine experiments of the paper (Appendix "Sine Task", "Zero-shot", "Mislabeled",
//! "N Context Sine"). Independent runs of one method (ranges, exclusion patterns,
//! mislabeling rates) train side by side as the run dimension of one learner.

use super::paper;
use super::plot::{line_plot, Plot, Series};
use super::report::{f4, pm, Table};
use super::resume;
use super::train::{train, train_observed, Curve, RunSpec};
use super::{keep, Opts};
use anyhow::{Context, Result};
use dmcm_meta::eval::{eval_set, summarize, zero_shot_sources, EvalSet, EVAL_SEED};
use dmcm_meta::{
    presets, Adapted, Learner, MetaConfig, Method, MislabelReading, Region, SineConfig, SineFamily, SineSampler,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const METHODS: [Method; 4] = [Method::Maml, Method::Anil, Method::Cavia, Method::Dmcm];

fn sampler(family: SineFamily, shots: usize, region: Option<Region>) -> SineSampler {
    SineSampler::new(SineConfig::new(family, shots), region)
}

fn curve_series(c: &Curve, run: usize, label: &str) -> Series {
    let e = &c.evals[run];
    Series {
        label: label.into(),
        x: c.steps.iter().map(|&s| s as f64).collect(),
        y: e.iter().map(|s| s.mean).collect(),
        band: Some((e.iter().map(|s| s.mean - s.ci95).collect(), e.iter().map(|s| s.mean + s.ci95).collect())),
        points: false,
        color: None,
    }
}

/// A line of means with a band of `k` spreads from (mean, spread) pairs.
fn spread_series(label: &str, x: Vec<f64>, pairs: &[(f64, f64)], k: f64) -> Series {
    Series {
        label: label.into(),
        x,
        y: pairs.iter().map(|p| p.0).collect(),
        band: Some((pairs.iter().map(|p| p.0 - k * p.1).collect(), pairs.iter().map(|p| p.0 + k * p.1).collect())),
        points: false,
        color: None,
    }
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    (m, (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n).sqrt())
}

/// Mean and std over a curve's runs (exclusion patterns) of evaluation `i`.
fn spread_at(c: &Curve, i: usize) -> (f64, f64) {
    mean_std(&c.evals.iter().map(|r| r[i].mean).collect::<Vec<_>>())
}

/// Fig. 3: loss vs meta-steps, full range and one 40 % range, 10-shot and 5-shot.
pub fn curves(o: &Opts) -> Result<Vec<Table>> {
    let steps = o.steps(6000, 300);
    let every = (steps / 24).max(1);
    let mut points =
        Table::new("Sine curves (every evaluation)", &["shots", "method", "range", "meta-step", "mse", "ci95"]);
    let mut summary = Table::new(
        &format!(
            "Sine loss after {steps} meta-steps (two factors, {} tasks, mean ± 95 % CI; paper Fig. 3{})",
            o.eval_tasks(),
            o.deviation()
        ),
        &["shots", "method", "full range", "40 % range", "paper, full range"],
    );
    let region = Region::exclude_cells(5, 15, &mut ChaCha8Rng::seed_from_u64(1));
    for shots in o.shots(&[10, 5]) {
        let eval = eval_set(SineFamily::TwoFactor, shots, o.eval_tasks(), EVAL_SEED, None)?;
        let (mut full, mut part) = (vec![], vec![]);
        for m in METHODS.into_iter().filter(|&m| o.wants(m)) {
            let runs = vec![
                RunSpec { label: "full".into(), sampler: sampler(SineFamily::TwoFactor, shots, None) },
                RunSpec { label: "40 %".into(), sampler: sampler(SineFamily::TwoFactor, shots, Some(region.clone())) },
            ];
            let what = format!("{} {shots}-shot", m.name());
            let c = train(&o.preset(m), runs, steps, every, &eval, &what, o.state(&what).as_deref())?;
            for (r, label) in c.labels.iter().enumerate() {
                for (s, e) in c.steps.iter().zip(&c.evals[r]) {
                    points.row(vec![
                        shots.to_string(),
                        m.name().into(),
                        label.clone(),
                        s.to_string(),
                        f4(e.mean),
                        f4(e.ci95),
                    ]);
                }
            }
            let last = |r: usize| c.evals[r].last().map_or("-".into(), |e| pm(e.mean, e.ci95));
            let paper = if shots == 10 {
                paper::lookup(&paper::CLEAN_MSE, m.name()).map_or("-".into(), f4)
            } else {
                "-".into()
            };
            summary.row(vec![shots.to_string(), m.name().into(), last(0), last(1), paper]);
            keep(o, &summary)?;
            keep(o, &points)?;
            full.push(curve_series(&c, 0, m.name()));
            part.push(curve_series(&c, 1, m.name()));
        }
        for (series, range, file) in [(full, "full range", "full"), (part, "40 % range (60 % excluded)", "40")] {
            let title = format!("{shots}-shot sine, {range}, evaluated on the full range");
            line_plot(
                &o.out.join(format!("curves_{shots}shot_{file}.png")),
                &Plot { title: &title, x_label: "meta-steps", y_label: "MSE", log_y: true },
                &series,
            )?;
        }
    }
    Ok(vec![summary, points])
}

/// Fig. 4: average loss at 2000 and 4000 meta-steps over random exclusion patterns.
pub fn ood(o: &Opts) -> Result<Vec<Table>> {
    let steps = o.steps(4000, 200);
    let patterns = o.patterns(30, 3);
    let half = steps / 2;
    let mut t = Table::new(
        &format!("Sine OOD ({patterns} exclusion patterns; mean ± std over patterns; paper Fig. 4{})", o.deviation()),
        &["shots", "excluded", "method", &format!("loss at {half}"), &format!("loss at {steps}")],
    );
    for shots in o.shots(if o.quick { &[10] } else { &[10, 5] }) {
        let eval = eval_set(SineFamily::TwoFactor, shots, o.eval_tasks(), EVAL_SEED, None)?;
        let mut at_half: Vec<Series> = vec![];
        let mut at_end: Vec<Series> = vec![];
        for m in METHODS.into_iter().filter(|&m| o.wants(m)) {
            let (mut xs, mut h, mut e) = (vec![], vec![], vec![]);
            for excluded in
                [10usize, 15, 20].into_iter().filter(|&e| o.excluded.is_empty() || o.excluded.contains(&(e as u32 * 4)))
            {
                let runs = (0..patterns)
                    .map(|p| {
                        let mut rng = ChaCha8Rng::seed_from_u64(1000 * excluded as u64 + p as u64);
                        let region = Region::exclude_cells(5, excluded, &mut rng);
                        RunSpec {
                            label: format!("pattern {p}"),
                            sampler: sampler(SineFamily::TwoFactor, shots, Some(region)),
                        }
                    })
                    .collect();
                let what = format!("{} {shots}-shot {}%", m.name(), excluded * 4);
                let c = train(&o.preset(m), runs, steps, half, &eval, &what, o.state(&what).as_deref())?;
                let (a, b) = (spread_at(&c, 1), spread_at(&c, c.steps.len() - 1));
                t.row(vec![
                    shots.to_string(),
                    format!("{} %", excluded * 4),
                    m.name().into(),
                    pm(a.0, a.1),
                    pm(b.0, b.1),
                ]);
                keep(o, &t)?;
                xs.push((excluded * 4) as f64);
                h.push(a);
                e.push(b);
            }
            at_half.push(spread_series(m.name(), xs.clone(), &h, 1.0));
            at_end.push(spread_series(m.name(), xs, &e, 1.0));
        }
        for (s, at) in [(at_half, half), (at_end, steps)] {
            let title = format!("{shots}-shot sine: loss at {at} meta-steps vs excluded range");
            line_plot(
                &o.out.join(format!("ood_{shots}shot_{at}.png")),
                &Plot { title: &title, x_label: "excluded %", y_label: "MSE (mean ± std over patterns)", log_y: true },
                &s,
            )?;
        }
    }
    Ok(vec![t])
}

struct ZeroShot {
    self_adapted: Vec<f64>,
    full: Vec<f64>,
    restricted: Vec<f64>,
}

/// The fixed zero-shot evaluation sets: targets, and for each context group the source
/// tasks it is adapted on, over the full amplitude range and over [1.5, 5]. Built once
/// and evaluated as often as wanted.
struct ZeroShotSets {
    target: EvalSet,
    sources: Vec<EvalSet>,
    restricted: EvalSet,
    restricted_sources: Vec<EvalSet>,
}

impl ZeroShotSets {
    fn new(family: SineFamily, groups: &[Vec<usize>], tasks: usize) -> Result<Self> {
        let target = eval_set(family, 10, tasks, EVAL_SEED, None)?;
        let sources = zero_shot_sources(&target, groups, 10, EVAL_SEED, None)?;
        let restricted = eval_set(family, 10, tasks, EVAL_SEED, Some(1.5))?;
        let restricted_sources = zero_shot_sources(&restricted, groups, 10, EVAL_SEED, Some(1.5))?;
        Ok(Self { target, sources, restricted, restricted_sources })
    }

    /// Self-adapted and zero-shot losses with `rounds` test-time rounds read as `reading`
    /// says.
    fn eval(&self, l: &mut Learner, reading: Reading, rounds: usize) -> Result<ZeroShot> {
        let train = |s: &[EvalSet]| s.iter().map(|e| e.train.shallow()).collect::<Vec<_>>();
        let was = (l.cfg.eval_reset, l.cfg.eval_keep_best, l.cfg.eval_rounds, l.cfg.eval_joint);
        (l.cfg.eval_reset, l.cfg.eval_keep_best, l.cfg.eval_rounds, l.cfg.eval_joint) =
            (reading.reset, reading.keep_best, rounds, reading.joint);
        let z = (|| -> Result<ZeroShot> {
            Ok(ZeroShot {
                self_adapted: l.evaluate(&self.target.train, &self.target.test)?.remove(0),
                full: l.zero_shot(&train(&self.sources), &self.target.test)?.remove(0),
                restricted: l.zero_shot(&train(&self.restricted_sources), &self.restricted.test)?.remove(0),
            })
        })();
        (l.cfg.eval_reset, l.cfg.eval_keep_best, l.cfg.eval_rounds, l.cfg.eval_joint) = was;
        z
    }

    /// One row per restricted target: its factors, its sources' factors, its loss.
    fn restricted_rows(&self, z: &ZeroShot, rounds: usize, reading: &str, t: &mut Table) {
        let fmt = |f: &[f64]| f.iter().map(|v| format!("{v:.3}")).collect::<Vec<_>>().join(" ");
        for (i, target) in self.restricted.factors.iter().enumerate() {
            let sources = self.restricted_sources.iter().map(|s| fmt(&s.factors[i])).collect::<Vec<_>>().join(" | ");
            t.row(vec![rounds.to_string(), reading.into(), fmt(target), sources, format!("{:.5}", z.restricted[i])]);
        }
    }
}

/// How test-time rounds are read: continuing from the previous round or resetting each
/// context before its turn, and whether each task keeps its best round (lowest loss on
/// its own adaptation points).
#[derive(Clone, Copy)]
struct Reading {
    name: &'static str,
    reset: bool,
    keep_best: bool,
    joint: bool,
}

const READINGS: [Reading; 3] = [
    Reading { name: "rounds continue", reset: false, keep_best: false, joint: false },
    Reading { name: "reset each round", reset: true, keep_best: false, joint: false },
    Reading { name: "reset, best round", reset: true, keep_best: true, joint: false },
];

/// A diagnostic beside the paper's sequential rounds (`zero-shot-rounds` only): every
/// context adapted together, each task keeping its best round.
const JOINT: Reading =
    Reading { name: "all contexts together, best round", reset: false, keep_best: true, joint: true };

/// Zero-shot recombination (Appendix "Zero-shot", Fig. 5 and the learning curve with the
/// recombination loop), two contexts `[A][P]` and three `[A][Y][P]` (`--contexts` picks one).
pub fn zero_shot(o: &Opts) -> Result<Vec<Table>> {
    if o.resume {
        anyhow::bail!("zero-shot does not resume (--resume): its measures along training live outside the model");
    }
    let steps = o.steps(6000, 300);
    let tasks = o.eval_tasks();
    let chains = o.chains.unwrap_or(1);
    let mut t = Table::new(
        &format!("Zero-shot recombination ({steps} meta-steps, three contexts {}; {chains} chain(s) per meta-step; {tasks} tasks, mean ± 95 % CI{})", (steps / 2).max(1), o.deviation()),
        &["contexts", "case", "ours, rounds continue", "ours, reset each round", "ours, reset, best round", "ours, same, 10 rounds", "paper"],
    );
    let mut curve = Table::new(
        "Zero-shot along training (100 tasks, amplitude in [1.5, 5] for recombination)",
        &["contexts", "test-time rounds", "meta-step", "self-adapted", "recombination"],
    );
    // The three-context setting costs about 8x per meta-step (45 tasks x 20 inner steps,
    // one graph over the chain): half the steps.
    let all = [
        ("2 [A][P]", SineFamily::TwoFactor, o.deviate(presets::zero_shot()), steps),
        ("3 [A][Y][P]", SineFamily::ThreeFactor, o.deviate(three_context_recombination(true)), (steps / 2).max(1)),
    ];
    for (label, family, mut cfg, steps) in
        all.into_iter().filter(|c| o.contexts.is_none_or(|k| c.0.starts_with(&k.to_string())))
    {
        cfg.chains = chains;
        let names: Vec<String> = family.names().iter().map(|s| s.to_string()).collect();
        let groups = cfg.group_factors(&names);
        let eval = eval_set(family, 10, tasks.min(200), EVAL_SEED, None)?;
        let runs = vec![RunSpec { label: label.into(), sampler: sampler(family, 10, None) }];
        let every = (steps / 10).max(1);
        let mut series: Vec<Series> = vec![];
        for r in READINGS {
            for what in ["self-adapted", "recombination"] {
                series.push(Series {
                    label: format!("{what}, {}", r.name),
                    x: vec![],
                    y: vec![],
                    band: None,
                    points: false,
                    color: None,
                });
            }
        }
        let along = ZeroShotSets::new(family, &groups, 100)?;
        let mut observe = |l: &mut Learner| -> Result<()> {
            for (i, r) in READINGS.into_iter().enumerate() {
                let rounds = l.cfg.eval_rounds;
                let z = along.eval(l, r, rounds)?;
                let (a, b) = (summarize(&z.self_adapted).mean, summarize(&z.restricted).mean);
                curve.row(vec![label.into(), r.name.into(), l.step.to_string(), f4(a), f4(b)]);
                for (j, v) in [a, b].into_iter().enumerate() {
                    series[2 * i + j].x.push(l.step as f64);
                    series[2 * i + j].y.push(v);
                }
            }
            keep(o, &curve)
        };
        let what = format!("DMCM {label} + loop");
        let mut c = train_observed(&cfg, runs, steps, every, &eval, &what, None, &mut observe)?;
        let k = &label[..1];
        line_plot(
            &o.out.join(format!("zero_shot_{k}ctx_training.png")),
            &Plot {
                title: &format!("DMCM {label} with the recombination loop"),
                x_label: "meta-step",
                y_label: "MSE (100 tasks)",
                log_y: true,
            },
            &series,
        )?;
        let sets = ZeroShotSets::new(family, &groups, tasks)?;
        let s_adapt = c.learner.cfg.eval_rounds;
        let mut z: Vec<ZeroShot> =
            READINGS.iter().map(|&r| sets.eval(&mut c.learner, r, s_adapt)).collect::<Result<_>>()?;
        z.push(sets.eval(&mut c.learner, READINGS[2], 10)?);
        // The trained model, for evaluations that should not need the training again.
        let ck = c.learner.checkpoint(&names)?;
        ck.write(&o.out.join(format!("zero_shot_{k}ctx.ckpt")))?;
        let paper: Vec<String> = if label.starts_with('2') {
            paper::ZERO_SHOT.iter().map(|&(_, m, ci)| pm(m, ci)).collect()
        } else {
            vec!["-".into(), "-".into(), f4(paper::RECOMBINATION_LOOP.0)]
        };
        let cases = ["self-adapted", "recombination, full range", "recombination, amplitude in [1.5, 5]"];
        for (i, (case, p)) in cases.into_iter().zip(paper).enumerate() {
            let cell = |z: &ZeroShot| {
                let v = [&z.self_adapted, &z.full, &z.restricted][i];
                let s = summarize(v);
                pm(s.mean, s.ci95)
            };
            t.row(vec![label.into(), case.into(), cell(&z[0]), cell(&z[1]), cell(&z[2]), cell(&z[3]), p]);
        }
        keep(o, &t)?;
        prediction_plot(
            o,
            &c.learner,
            family,
            &groups,
            &format!("zero_shot_{k}ctx.png"),
            &format!("DMCM {label}: zero-shot predictions (Fig. 5)"),
        )?;
    }
    Ok(vec![t, curve])
}

/// Prediction plots like Fig. 5: the truth and the zero-shot prediction of three tasks.
fn prediction_plot(
    o: &Opts,
    l: &Learner,
    family: SineFamily,
    groups: &[Vec<usize>],
    file: &str,
    title: &str,
) -> Result<()> {
    let target = eval_set(family, 10, 3, EVAL_SEED + 5, Some(1.5))?;
    let sources = zero_shot_sources(&target, groups, 10, EVAL_SEED + 5, Some(1.5))?;
    let joined = l.zero_shot_contexts(&sources.iter().map(|s| s.train.shallow()).collect::<Vec<_>>())?;
    let zero = l.predict(&Adapted::Contexts(joined), &target.test.x);
    let v = |t: &tch::Tensor| Vec::<f64>::try_from(t.to_kind(tch::Kind::Double).flatten(0, -1)).unwrap_or_default();
    let (x, y, zero) = (v(&target.test.x), v(&target.test.y), v(&zero));
    let n = 100;
    let mut series = vec![];
    for i in 0..3 {
        let r = i * n..(i + 1) * n;
        let s = |label: String, y: &[f64], points: bool| {
            let every = if points { 4 } else { 1 };
            Series {
                label,
                x: x[r.clone()].iter().step_by(every).cloned().collect(),
                y: y[r.clone()].iter().step_by(every).cloned().collect(),
                band: None,
                points,
                color: Some(i),
            }
        };
        series.push(s(format!("task {i}: truth (line)"), &y, false));
        series.push(s(format!("task {i}: zero-shot (dots)"), &zero, true));
    }
    line_plot(&o.out.join(file), &Plot { title, x_label: "x", y_label: "y", log_y: false }, &series)
}

/// The zero-shot table (two contexts) and prediction plots for two and three contexts.
/// A trained DMCM model's zero-shot recombination against the number of test-time rounds,
/// with rounds that reset each context and rounds that continue.
pub fn zero_shot_rounds(o: &Opts) -> Result<Vec<Table>> {
    let path = o
        .checkpoint
        .as_ref()
        .context("zero-shot-rounds needs --checkpoint (the .ckpt `dmcm sine zero-shot` writes)")?;
    let ck = dmcm_schema::ModelCheckpoint::read(path)?;
    let (mut l, names) = Learner::from_checkpoint(&ck)?;
    if !o.eval_order.is_empty() {
        l.cfg.eval_order = o.eval_order.clone();
        l.cfg.test_order().map_err(anyhow::Error::msg)?;
    }
    let family = match names.len() {
        2 => SineFamily::TwoFactor,
        3 => SineFamily::ThreeFactor,
        4 => SineFamily::FourFactor,
        n => anyhow::bail!("{}: a model of {n} factors is not a sine model", path.display()),
    };
    let groups = l.cfg.group_factors(&names);
    let tasks = o.eval_tasks();
    let mut t = Table::new(
        &format!("Zero-shot vs test-time rounds ({}, step {}, {tasks} tasks, mean ± 95 % CI)", path.display(), l.step),
        &[
            "rounds",
            "test-time rounds",
            "self-adapted",
            "recombination, full range",
            "recombination, amplitude in [1.5, 5]",
        ],
    );
    let sets = ZeroShotSets::new(family, &groups, tasks)?;
    let mut per_task = Table::new(
        "",
        &["rounds", "test-time rounds", "target factors", "source factors per context", "recombination"],
    );
    for &rounds in &o.rounds {
        for r in READINGS.into_iter().chain([JOINT]) {
            let z = sets.eval(&mut l, r, rounds.max(1))?;
            sets.restricted_rows(&z, rounds, r.name, &mut per_task);
            let c = |v: &[f64]| {
                let s = summarize(v);
                pm(s.mean, s.ci95)
            };
            t.row(vec![rounds.to_string(), r.name.into(), c(&z.self_adapted), c(&z.full), c(&z.restricted)]);
        }
    }
    // Per target task (amplitude in [1.5, 5]): where the recombination error comes from.
    per_task.write_csv(&o.out.join("zeroshot_tasks_restricted.csv"))?;
    // Fig. 5 from this model, read as the zero-shot preset does: the paper's three
    // rounds, each context reset before its turn, each task keeping its best round.
    (l.cfg.eval_reset, l.cfg.eval_rounds, l.cfg.eval_keep_best) = (true, 3, true);
    let k = names.len();
    prediction_plot(
        o,
        &l,
        family,
        &groups,
        &format!("zero_shot_{k}ctx_best_round.png"),
        &format!("DMCM, {k} contexts: zero-shot predictions, best of 3 reset rounds (Fig. 5)"),
    )?;
    Ok(vec![t])
}

/// Three contexts (3[A][Y][P]) in the N-context setting, with or without the loop.
fn three_context_recombination(loop_on: bool) -> MetaConfig {
    let mut c = presets::n_context("3[A][Y][P]", false).expect("known configuration");
    c.recombination = loop_on;
    // As in the zero-shot preset: the loop needs gradients through carried contexts, and
    // test-time rounds reset each context (loop on vs off: 0.29 vs 3.29 that way, 0.91
    // vs 3.48 with rounds that continue, 1500 meta-steps).
    if loop_on {
        c.carry = dmcm_meta::Carry::Differentiable;
    }
    c.eval_reset = true;
    c
}

/// Clean / 10 % / 20 % mislabeled tasks, DMCM and CAVIA, 10-shot, 6000 meta-steps, under
/// both readings of a wrong label (`MislabelReading`): all five runs of a method side by
/// side in one learner, on the same seeds.
pub fn mislabeled(o: &Opts) -> Result<Vec<Table>> {
    let steps = o.steps(6000, 300);
    let eval = eval_set(SineFamily::TwoFactor, 10, o.eval_tasks(), EVAL_SEED, None)?;
    let mut t = Table::new(
        &format!("Mislabeled tasks ({steps} meta-steps, 10-shot, mean ± 95 % CI)"),
        &["method", "reading", "clean", "10 %", "20 %", "increase at 20 %", "paper clean / 10 % / 20 %"],
    );
    let readings =
        [(MislabelReading::Steer, "label steers adaptation"), (MislabelReading::Data, "label picks the data")];
    for m in [Method::Dmcm, Method::Cavia].into_iter().filter(|&m| o.wants(m)) {
        let mut runs = vec![RunSpec { label: "clean".into(), sampler: sampler(SineFamily::TwoFactor, 10, None) }];
        for (reading, name) in readings {
            for p in [0.1, 0.2] {
                let cfg =
                    SineConfig { mislabel: p, mislabel_reading: reading, ..SineConfig::new(SineFamily::TwoFactor, 10) };
                runs.push(RunSpec { label: format!("{name} {p}"), sampler: SineSampler::new(cfg, None) });
            }
        }
        let what = format!("{} mislabeled", m.name());
        let c = train(&o.preset(m), runs, steps, steps, &eval, &what, o.state(&what).as_deref())?;
        let last: Vec<_> = c.evals.iter().map(|r| *r.last().expect("evaluated at the end")).collect();
        let paper = paper::MISLABELED.iter().find(|(n, _)| *n == m.name()).map(|(_, v)| *v).context("paper row")?;
        for (k, (_, name)) in readings.into_iter().enumerate() {
            let (a, b) = (last[1 + 2 * k], last[2 + 2 * k]);
            t.row(vec![
                m.name().into(),
                name.into(),
                pm(last[0].mean, last[0].ci95),
                pm(a.mean, a.ci95),
                pm(b.mean, b.ci95),
                format!("{:.0} %", 100.0 * (b.mean / last[0].mean - 1.0)),
                format!("{} / {} / {}", f4(paper[0]), f4(paper[1]), f4(paper[2])),
            ]);
        }
        keep(o, &t)?;
    }
    Ok(vec![t])
}

/// 1 to 4 contexts on the three-factor sine, full range and OOD (each factor in 4
/// intervals, 2 used), and the three-context recombination loss with and without the loop.
pub fn n_context(o: &Opts) -> Result<Vec<Table>> {
    let steps = o.steps(4000, 200);
    let patterns = o.patterns(40, 2);
    let mut t = Table::new(
        &format!(
            "N contexts ({steps} meta-steps; full: mean ± 95 % CI; OOD: mean ± std over {patterns} patterns{})",
            if o.contexts_at_input { "; every context at the input (a deviation)" } else { "" }
        ),
        &["configuration", "full range", "OOD", "wall s"],
    );
    let mut curves = Table::new(
        "N contexts along training (full: mean and 95 % CI; OOD: mean and std over patterns)",
        &["configuration", "range", "meta-step", "mse", "ci95 or std"],
    );
    let (mut full_series, mut ood_series) = (vec![], vec![]);
    if let Some(bad) = o.configurations.iter().find(|c| !presets::N_CONTEXT.contains(&c.as_str())) {
        anyhow::bail!("--configuration: {bad:?} is not one of the paper's {:?}", presets::N_CONTEXT);
    }
    let configurations: Vec<&str> = if o.loop_only {
        vec![]
    } else {
        presets::N_CONTEXT
            .into_iter()
            .filter(|c| o.configurations.is_empty() || o.configurations.iter().any(|n| n == c))
            .collect()
    };
    for name in configurations {
        let family = if name.starts_with('4') { SineFamily::FourFactor } else { SineFamily::ThreeFactor };
        let factors = family.names().len();
        let eval = eval_set(family, 10, o.eval_tasks(), EVAL_SEED, None)?;
        let full_cfg = o.layout(presets::n_context(name, false).context("preset")?);
        let ood_cfg = o.layout(presets::n_context(name, true).context("preset")?);
        let every = (steps / 10).max(1);
        let what = format!("{name} full");
        let full = train(
            &full_cfg,
            vec![RunSpec { label: "full".into(), sampler: sampler(family, 10, None) }],
            steps,
            every,
            &eval,
            &what,
            o.state(&what).as_deref(),
        )?;
        let f = full.evals[0].last().copied().context("evaluated")?;
        // The model, for other test-time readings (`dmcm sine zero-shot-rounds --checkpoint`).
        let factor_names: Vec<String> = family.names().iter().map(|s| s.to_string()).collect();
        full.learner.checkpoint(&factor_names)?.write(&o.out.join(format!("{}.ckpt", resume::slug(&what))))?;
        full_series.push(curve_series(&full, 0, name));
        for (s, e) in full.steps.iter().zip(&full.evals[0]) {
            curves.row(vec![name.into(), "full".into(), s.to_string(), f4(e.mean), f4(e.ci95)]);
        }
        // `--patterns 0`: the full range only (the OOD half costs about 40 times as much).
        let mut seconds = full.seconds;
        let ood_cell = if patterns == 0 {
            "-".to_string()
        } else {
            let runs = (0..patterns)
                .map(|p| {
                    let region = Region::per_factor(factors, 4, 2, &mut ChaCha8Rng::seed_from_u64(500 + p as u64));
                    RunSpec { label: format!("pattern {p}"), sampler: sampler(family, 10, Some(region)) }
                })
                .collect();
            let what = format!("{name} OOD");
            let ood = train(&ood_cfg, runs, steps, every, &eval, &what, o.state(&what).as_deref())?;
            seconds += ood.seconds;
            let per_eval: Vec<(f64, f64)> = (0..ood.steps.len()).map(|i| spread_at(&ood, i)).collect();
            for (s, (m, sd)) in ood.steps.iter().zip(&per_eval) {
                curves.row(vec![name.into(), "OOD".into(), s.to_string(), f4(*m), f4(*sd)]);
            }
            ood_series.push(spread_series(name, ood.steps.iter().map(|&s| s as f64).collect(), &per_eval, 0.25));
            let (m, sd) = per_eval.last().copied().context("evaluated")?;
            pm(m, sd)
        };
        t.row(vec![name.into(), pm(f.mean, f.ci95), ood_cell, format!("{seconds:.0}")]);
        keep(o, &t)?;
        keep(o, &curves)?;
    }
    for (s, file, title) in [
        (full_series, "n_context_full.png", "Three-factor sine, full range (95 % CI)"),
        (ood_series, "n_context_ood.png", "Three-factor sine, OOD (0.25 std over patterns)"),
    ] {
        if !s.is_empty() {
            line_plot(&o.out.join(file), &Plot { title, x_label: "meta-steps", y_label: "MSE", log_y: true }, &s)?;
        }
    }
    if !o.configurations.is_empty() {
        return Ok(vec![t]);
    }
    let mut r = Table::new(
        &format!(
            "Three-context recombination loss ({steps} meta-steps, amplitude in [1.5, 5], mean ± 95 % CI{})",
            o.deviation()
        ),
        &[
            "recombination loop",
            "self-adapted",
            "zero-shot, rounds continue",
            "zero-shot, reset each round",
            "paper zero-shot",
        ],
    );
    let family = SineFamily::ThreeFactor;
    let names: Vec<String> = family.names().iter().map(|s| s.to_string()).collect();
    let eval = eval_set(family, 10, o.eval_tasks().min(200), EVAL_SEED, None)?;
    for (on, paper) in [(true, paper::RECOMBINATION_LOOP.0), (false, paper::RECOMBINATION_LOOP.1)] {
        let cfg =
            if on { o.deviate(three_context_recombination(on)) } else { o.layout(three_context_recombination(on)) };
        let runs = vec![RunSpec { label: "3".into(), sampler: sampler(family, 10, None) }];
        let what = format!("3[A][Y][P] loop {}", if on { "on" } else { "off" });
        let mut c = train(&cfg, runs, steps, steps, &eval, &what, o.state(&what).as_deref())?;
        let groups = cfg.group_factors(&names);
        let sets = ZeroShotSets::new(family, &groups, o.eval_tasks())?;
        let s_adapt = c.learner.cfg.eval_rounds;
        let z = sets.eval(&mut c.learner, READINGS[0], s_adapt)?;
        let zr = sets.eval(&mut c.learner, READINGS[1], s_adapt)?;
        let (a, b, br) = (summarize(&z.self_adapted), summarize(&z.restricted), summarize(&zr.restricted));
        r.row(vec![
            if on { "on" } else { "off" }.into(),
            pm(a.mean, a.ci95),
            pm(b.mean, b.ci95),
            pm(br.mean, br.ci95),
            f4(paper),
        ]);
    }
    Ok(if o.loop_only { vec![r] } else { vec![t, r] })
}

/// The context-size figure: `[A, P][Y]` with 1 to 6 parameters per context, full range of
/// the three-factor sine, evaluation curves with 95 % CIs.
pub fn context_size(o: &Opts) -> Result<Vec<Table>> {
    let steps = o.steps(4000, 200);
    let every = (steps / 20).max(1);
    let family = SineFamily::ThreeFactor;
    let eval = eval_set(family, 10, o.eval_tasks(), EVAL_SEED, None)?;
    let mut t = Table::new(
        &format!("Context size ([A, P][Y], {steps} meta-steps, {} tasks, mean ± 95 % CI)", o.eval_tasks()),
        &["parameters per context", "loss at half", "final loss", "best along training", "wall s"],
    );
    let mut points =
        Table::new("Context size curves (every evaluation)", &["parameters per context", "meta-step", "mse", "ci95"]);
    let mut series = vec![];
    for dim in presets::CONTEXT_SIZES {
        let runs = vec![RunSpec { label: format!("{dim}"), sampler: sampler(family, 10, None) }];
        let what = format!("[A, P][Y] x {dim}");
        let c = train(&presets::context_size(dim), runs, steps, every, &eval, &what, o.state(&what).as_deref())?;
        let e = &c.evals[0];
        for (s, v) in c.steps.iter().zip(e) {
            points.row(vec![dim.to_string(), s.to_string(), f4(v.mean), f4(v.ci95)]);
        }
        let at = |i: usize| e.get(i).map_or("-".into(), |v| pm(v.mean, v.ci95));
        let best = e.iter().map(|v| v.mean).fold(f64::INFINITY, f64::min);
        t.row(vec![dim.to_string(), at(e.len() / 2), at(e.len() - 1), f4(best), format!("{:.0}", c.seconds)]);
        keep(o, &t)?;
        keep(o, &points)?;
        series.push(curve_series(&c, 0, &format!("{dim} per context")));
    }
    line_plot(
        &o.out.join("context_size.png"),
        &Plot {
            title: "[A, P][Y]: parameters per context vector (95 % CI)",
            x_label: "meta-steps",
            y_label: "MSE",
            log_y: true,
        },
        &series,
    )?;
    Ok(vec![t, points])
}

/// Gradients through carried contexts or not: the same DMCM runs in both modes, loss
/// and wall time side by side (the paper leaves this open).
pub fn carry(o: &Opts) -> Result<Vec<Table>> {
    let mut t = Table::new(
        "Carried contexts: detached vs differentiable (mean ± 95 % CI)",
        &["setting", "meta-steps", "carry", "eval MSE", "train s", "s per 100 steps"],
    );
    let two = presets::sine(Method::Dmcm);
    let three = presets::n_context("3[A][Y][P]", false).context("preset")?;
    for (label, family, cfg, steps) in [
        ("two-factor, paper sine setting", SineFamily::TwoFactor, two, o.steps(3000, 200)),
        // Five times the cost per step (45 tasks x 20 inner steps): a fifth of the steps.
        ("three-factor, 3[A][Y][P]", SineFamily::ThreeFactor, three, (o.steps(3000, 200) / 5).max(1)),
    ] {
        let eval = eval_set(family, 10, o.eval_tasks(), EVAL_SEED, None)?;
        for carry in [dmcm_meta::Carry::Detached, dmcm_meta::Carry::Differentiable] {
            let c = MetaConfig { carry, ..cfg.clone() };
            let runs = vec![RunSpec { label: "run".into(), sampler: sampler(family, 10, None) }];
            let what = format!("{label} {carry:?}");
            let curve = train(&c, runs, steps, steps, &eval, &what, o.state(&what).as_deref())?;
            let e = curve.evals[0].last().copied().context("evaluated")?;
            let tm = &curve.learner.timing;
            let train_s = tm.sampling_s + tm.forward_s + tm.backward_s + tm.optimizer_s;
            t.row(vec![
                label.into(),
                steps.to_string(),
                format!("{carry:?}").to_lowercase(),
                pm(e.mean, e.ci95),
                format!("{train_s:.1}"),
                format!("{:.2}", 100.0 * train_s / steps as f64),
            ]);
        }
    }
    Ok(vec![t])
}
