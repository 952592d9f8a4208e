//! The paper's sine settings (Appendix "Sine Task", "Zero-shot", "N Context Sine") as
//! configs, so that experiments, topologies and tests start from the same numbers.

use super::config::{Carry, ContextGroup, MetaConfig, Method};

fn ctx(name: &str, dim: usize, layer: usize, factors: &[&str]) -> ContextGroup {
    ContextGroup { name: name.into(), dim, layer, factors: factors.iter().map(|f| f.to_string()).collect() }
}

fn base(method: Method, inner_lr: f64) -> MetaConfig {
    MetaConfig {
        method,
        hidden: vec![40, 40],
        contexts: vec![],
        inner_steps: 10,
        inner_lr,
        inner_lr_decay: 1.0,
        first_order: false,
        meta_lr: 0.001,
        tasks_per_step: 25,
        warmup: 0,
        recombination: false,
        recombination_weight: 1.0,
        carry: Carry::Detached,
        chains: 1,
        eval_rounds: 1,
        eval_reset: false,
        eval_order: vec![],
        eval_keep_best: false,
        eval_joint: false,
        seed: 0,
    }
}

/// Two-factor sine (A, P): meta lr 0.001, 10 inner steps, 25 tasks, hidden 40-40;
/// inner lr 0.1 (0.001 for MAML); CAVIA 6 context parameters; DMCM 3 per context,
/// B = 10, S_adapt = 10, no recombination. "All four algorithms use the same number of
/// meta-gradient updates, DMCM applies additional inner-loop sequences before the
/// warm-up stage": DMCM's chain is the B warm-up tasks plus the 25 tasks of the
/// meta-loss, N = 35 (with N = 25, 15 tasks of meta-loss, its OOD loss at 60 % excluded
/// was 0.065 against 0.046, 30 patterns, 4000 steps).
pub fn sine(method: Method) -> MetaConfig {
    match method {
        Method::Maml => base(method, 0.001),
        Method::Anil => base(method, 0.1),
        Method::Cavia => MetaConfig { contexts: vec![ctx("task", 6, 0, &["A", "P"])], ..base(method, 0.1) },
        Method::Dmcm => MetaConfig {
            contexts: vec![ctx("amplitude", 3, 0, &["A"]), ctx("phase", 3, 0, &["P"])],
            warmup: 10,
            tasks_per_step: 35,
            eval_rounds: 10,
            ..base(method, 0.1)
        },
    }
}

/// The zero-shot setting: two contexts of 3 at the input, inner lr 0.08 x 0.92 per step,
/// 30 inner steps, B = 10, 25 tasks, S_adapt = 3, recombination on. Gradients flow
/// through carried contexts: the recombination loss needs them (after 1000 meta-steps it
/// is 0.47 with them and 2.1 without, `README.md`, "Carried contexts").
///
/// Test time (the paper leaves it open beyond S_adapt): each round resets the context
/// whose turn it is, as the chain does; phase is adapted before amplitude (an amplitude
/// fitted while the phase context is still zero absorbs phase); and each task keeps its
/// best round, because a reset phase context next to a large adapted amplitude can
/// overshoot and spoil a fit. Each choice was made on tasks drawn apart from the fixed
/// evaluation set; on the 4000-step model zero-shot on amplitude [1.5, 5] goes from
/// 1.40 (continuing, amplitude first) to 0.130 (reset) to 0.093 (all three).
pub fn zero_shot() -> MetaConfig {
    MetaConfig {
        carry: Carry::Differentiable,
        inner_steps: 30,
        inner_lr: 0.08,
        inner_lr_decay: 0.92,
        // "Each meta-update aggregates over 25 tasks", with no word of extra warm-up
        // sequences here: the chain is 25 tasks, B = 10 of them warm-up.
        tasks_per_step: 25,
        recombination: true,
        eval_rounds: 3,
        eval_reset: true,
        eval_order: vec!["phase".into(), "amplitude".into()],
        eval_keep_best: true,
        ..sine(Method::Dmcm)
    }
}

/// The N-context configurations of the three-factor sine, by the paper's names.
pub const N_CONTEXT: [&str; 5] = ["1[A,P,Y]", "2[A][Y]", "2[A,Y][P]", "3[A][Y][P]", "4[A1][A2][Y][P]"];

/// Inner lr 0.05 x 0.92, meta lr 0.00033, 20 inner steps, four hidden layers of 40,
/// 45 tasks, B = 20, S_adapt 5 (full range) or 10 (`ood`).
pub fn n_context(name: &str, ood: bool) -> Option<MetaConfig> {
    let contexts = match name {
        "1[A,P,Y]" => vec![ctx("all", 9, 0, &["A", "P", "Y"])],
        "2[A][Y]" => vec![ctx("amplitude", 4, 0, &["A"]), ctx("shift", 4, 0, &["Y"])],
        "2[A,Y][P]" => vec![ctx("amplitude+shift", 4, 0, &["A", "Y"]), ctx("phase", 4, 0, &["P"])],
        "3[A][Y][P]" => vec![ctx("amplitude", 3, 1, &["A"]), ctx("shift", 3, 2, &["Y"]), ctx("phase", 3, 0, &["P"])],
        "4[A1][A2][Y][P]" => vec![
            ctx("amplitude1", 2, 1, &["A1"]),
            ctx("amplitude2", 2, 1, &["A2"]),
            ctx("shift", 2, 2, &["Y"]),
            ctx("phase", 2, 0, &["P"]),
        ],
        _ => return None,
    };
    Some(MetaConfig {
        method: Method::Dmcm,
        hidden: vec![40; 4],
        contexts,
        inner_steps: 20,
        inner_lr: 0.05,
        inner_lr_decay: 0.92,
        meta_lr: 0.00033,
        tasks_per_step: 45,
        warmup: 20,
        eval_rounds: if ood { 10 } else { 5 },
        ..base(Method::Dmcm, 0.05)
    })
}

/// Context sizes of the context-size figure (Appendix "Number of Parameter Variation at
/// Context Vector"): 1 to 6 parameters per context vector.
pub const CONTEXT_SIZES: [usize; 6] = [1, 2, 3, 4, 5, 6];

/// The context-size figure's model: two contexts, amplitude and phase entangled in one,
/// y-shift in the other, each of `dim` parameters, in the N-context setting (full range,
/// S_adapt 5). The paper does not say where they join the network: both at the input, as
/// in its other two-context configurations.
pub fn context_size(dim: usize) -> MetaConfig {
    MetaConfig {
        contexts: vec![ctx("amplitude+phase", dim, 0, &["A", "P"]), ctx("shift", dim, 0, &["Y"])],
        ..n_context("2[A,Y][P]", false).expect("known configuration")
    }
}

/// The N-context setting for a baseline (timing table): same network and rates.
pub fn n_context_baseline(method: Method) -> MetaConfig {
    let mut c = n_context("1[A,P,Y]", false).expect("known configuration");
    c.method = method;
    c.warmup = 0;
    c.eval_rounds = 1;
    match method {
        Method::Cavia => {}
        _ => c.contexts.clear(),
    }
    if method == Method::Maml {
        c.inner_lr = 0.001;
    }
    c
}
