//! The headline figure of one stage's output, for the first table of `dmcm report
//! --stages`: read from the text or JSON the stage wrote (the same files the report shows
//! below), never typed in.

use std::path::Path;

/// A stage's headline: its figure and whether its goal is met (where it has one).
#[derive(Clone, Debug, PartialEq)]
pub struct Headline {
    pub figure: String,
    pub goal: String,
}

impl Headline {
    fn of(figure: impl Into<String>) -> Headline {
        Headline { figure: figure.into(), goal: "-".into() }
    }
}

/// The number that follows `label` on a line of `text` (e.g. "0.3387 ± 0.0480").
fn after<'a>(text: &'a str, label: &str) -> Option<&'a str> {
    text.lines()
        .find_map(|l| l.trim_start().strip_prefix(label))
        .map(|r| r.trim().split(" (").next().unwrap_or("").trim())
}

/// The walking check and any output with goal lines: met when every goal is.
fn goals(text: &str) -> Option<Headline> {
    let mut condition = "";
    let mut parts = Vec::new();
    let mut all_met = true;
    for line in text.lines() {
        if !line.starts_with(' ') && !line.starts_with("policy ") {
            condition = line.trim();
        }
        if let Some(goal) = line.trim_start().strip_prefix("goal: ") {
            let met = goal.contains(": met");
            all_met &= met;
            let figure = goal.rsplit_once('(').map_or("", |(_, f)| f.trim_end_matches(')'));
            parts.push(format!("{condition} {figure}"));
        }
    }
    (!parts.is_empty())
        .then(|| Headline { figure: parts.join("; "), goal: if all_met { "met" } else { "NOT met" }.into() })
}

/// A collection summary: "DATASET: N tasks, M samples, F falls, ...".
fn collection(text: &str) -> Option<Headline> {
    let line = text.lines().find(|l| l.contains(" tasks, ") && l.contains(" falls"))?;
    let after_colon = line.split_once(": ")?.1;
    let mut fields = after_colon.split(", ");
    let tasks = fields.next()?;
    let falls = fields.find(|f| f.ends_with(" falls"))?;
    Some(Headline::of(format!("{tasks}, {falls}")))
}

/// `dmcm go1 eval`: recombined against random contexts; met when the paired gap's
/// interval lies below zero.
fn dynamics_model(text: &str) -> Option<Headline> {
    let recombined = after(text, "zero-shot recombined")?;
    let random = after(text, "contexts of other factor values")?;
    let gap = after(text, "recombined - other values (paired)")?;
    let (g, ci) = gap.split_once(" ± ")?;
    let (g, ci): (f64, f64) = (g.trim().parse().ok()?, ci.trim().parse().ok()?);
    Some(Headline {
        figure: format!("recombined {recombined}, random {random}, gap {gap}"),
        goal: if g + ci < 0.0 { "met" } else { "NOT met" }.into(),
    })
}

/// `dmcm go1 policy-eval`: each policy's first condition, its successes of the trials.
fn policy_eval(text: &str) -> Option<Headline> {
    let mut parts = Vec::new();
    let mut lines = text.lines().peekable();
    while let Some(line) = lines.next() {
        let Some(rest) = line.strip_prefix("policy ") else { continue };
        let (policy, rest) = rest.split_once(" (")?;
        let trials = rest.split_whitespace().next()?;
        let name = Path::new(policy).file_stem().map_or(policy.to_string(), |s| s.to_string_lossy().into_owned());
        let condition = lines.next()?.split_whitespace().next()?.to_string();
        let ours = lines.by_ref().find(|l| l.trim_start().starts_with("ours"))?;
        let success = ours.split_whitespace().nth(1)?;
        parts.push(format!("{name}: {condition} {success} of {trials}"));
    }
    (!parts.is_empty()).then(|| Headline::of(parts.join("; ")))
}

/// `dmcm sine zero-shot`: the restricted recombination, reset rounds keeping the best.
fn zero_shot(text: &str) -> Option<Headline> {
    let line = text.lines().find(|l| l.contains("recombination, amplitude in [1.5, 5]"))?;
    let values: Vec<&str> = line.split("  ").map(str::trim).filter(|v| v.contains(" ± ")).collect();
    let best = values.get(2)?;
    Some(Headline::of(format!("recombination, amplitude in [1.5, 5]: {best}")))
}

/// A `dmcm run --json` report: the meta-learner's evaluation, the PPO learner's last window.
fn run_report(json: &serde_json::Value) -> Option<Headline> {
    let actors = json.get("actors")?.as_object()?;
    let mut parts = Vec::new();
    for (name, a) in actors {
        let s = a.get("summary")?;
        match a.get("kind")?.as_str()? {
            "meta_learner" => {
                let (mse, ci) = (s.get("eval_mse")?.as_f64()?, s.get("eval_ci95")?.as_f64()?);
                parts.push(format!("{name}: eval MSE {mse:.4} ± {ci:.4} after {} steps", s.get("steps")?));
            }
            "ppo_learner" => {
                if let Some(rmse) = s.get("velocity_rmse").and_then(|v| v.as_f64()) {
                    parts.push(format!("{name}: velocity RMSE {rmse:.3}"));
                }
            }
            _ => {}
        }
    }
    (!parts.is_empty()).then(|| Headline::of(parts.join("; ")))
}

/// The headline of the file a stage wrote; "-" where it has none (a plot, a listing).
pub fn headline(path: &Path) -> Headline {
    let none = Headline::of("-");
    let Ok(text) = std::fs::read_to_string(path) else { return none };
    if path.extension().is_some_and(|e| e == "json") {
        return serde_json::from_str(&text).ok().as_ref().and_then(run_report).unwrap_or(none);
    }
    goals(&text)
        .or_else(|| dynamics_model(&text))
        .or_else(|| policy_eval(&text))
        .or_else(|| zero_shot(&text))
        .or_else(|| collection(&text))
        .unwrap_or(none)
}

#[cfg(test)]
mod tests {
    use super::*;

    const WALK: &str = "policy out/go1-walk.ckpt (50 trials per condition, 20 s episodes, seed 0); the paper's rows scaled to 50 trials:
walk_flat
                         success  vel RMSE
  ours                        50    0.0654
  goal: >= 95 % of trials without a fall and velocity RMSE <= 0.15 m/s: met (100.0 %, 0.0654)
walk_waves_0.04
                         success  vel RMSE
  ours                        44    0.1880
  goal: >= 95 % of trials without a fall and velocity RMSE <= 0.15 m/s: NOT met (88.0 %, 0.1880)
";

    #[test]
    fn each_output_gives_its_figure_and_goal() {
        let w = goals(WALK).unwrap();
        assert_eq!(w.figure, "walk_flat 100.0 %, 0.0654; walk_waves_0.04 88.0 %, 0.1880");
        assert_eq!(w.goal, "NOT met");
        assert_eq!(policy_eval(WALK).unwrap().figure, "go1-walk: walk_flat 50 of 50");
        let model = "  self-adapted                       0.3381 ± 0.0479 (100 targets)
  zero-shot recombined               0.3387 ± 0.0480 (100 targets)
  contexts of other factor values    0.3391 ± 0.0480 (100 targets)
  recombined - other values (paired) -0.0004 ± 0.0002 (100 targets)
";
        let m = dynamics_model(model).unwrap();
        assert_eq!(m.figure, "recombined 0.3387 ± 0.0480, random 0.3391 ± 0.0480, gap -0.0004 ± 0.0002");
        assert_eq!(m.goal, "met");
        assert_eq!(dynamics_model(&model.replace("-0.0004 ± 0.0002", "-0.0004 ± 0.0009")).unwrap().goal, "NOT met");
        let collect = "out/go1-dataset.mcap: 24 tasks, 47941 samples, 59 falls, 2.53 m walked per task on average";
        assert_eq!(collection(collect).unwrap().figure, "24 tasks, 59 falls");
        let zs = "2 [A][P]     recombination, amplitude in [1.5, 5]  1.8443 ± 0.2707        1.9176 ± 0.2702         1.9148 ± 0.2692          1.8922 ± 0.2743        0.0893 ± 0.0090";
        assert_eq!(zero_shot(zs).unwrap().figure, "recombination, amplitude in [1.5, 5]: 1.9148 ± 0.2692");
        let run: serde_json::Value = serde_json::json!({"actors": {"learner": {"kind": "meta_learner",
            "summary": {"eval_mse": 0.223, "eval_ci95": 0.0298, "steps": 600}}}});
        assert_eq!(run_report(&run).unwrap().figure, "learner: eval MSE 0.2230 ± 0.0298 after 600 steps");
    }
}
