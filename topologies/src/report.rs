//! `dmcm report`: one Markdown file from the outputs of a run's stages (`make run`):
//! each text output as a fenced block under its title, each PNG as an image beside the
//! report. A missing output is an error that names it, so a report never hides a stage
//! that did not run. With `--stages` (the rows `scripts/stage.sh` writes) the report opens
//! with one table: each stage, its headline figure (`headline.rs`), the paper's figure
//! where there is one, whether its goal is met, and its wall time.

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

/// One section: its title and the file it shows.
#[derive(Clone, Debug, PartialEq)]
pub struct Section {
    pub title: String,
    pub path: PathBuf,
}

/// Parses `TITLE=PATH`.
pub fn parse_section(s: &str) -> Result<Section, String> {
    let (title, path) = s.split_once('=').ok_or_else(|| format!("`{s}`: a section is TITLE=PATH"))?;
    if title.trim().is_empty() || path.trim().is_empty() {
        return Err(format!("`{s}`: a section needs a title and a path"));
    }
    Ok(Section { title: title.trim().into(), path: PathBuf::from(path.trim()) })
}

/// `path` as the report at `out` links it: relative to the report's folder where it
/// lies below it.
fn link(path: &Path, out: &Path) -> String {
    let dir = out.parent().unwrap_or(Path::new(""));
    path.strip_prefix(dir).unwrap_or(path).display().to_string()
}

/// One row of a stages file: name, output file, the paper's figure, seconds.
#[derive(Clone, Debug, PartialEq)]
pub struct Stage {
    pub name: String,
    pub output: PathBuf,
    pub paper: String,
    pub seconds: f64,
}

/// Reads the tab-separated rows `scripts/stage.sh` appends.
pub fn read_stages(path: &Path) -> Result<Vec<Stage>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading the stages file {}", path.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            let f: Vec<&str> = l.split('\t').collect();
            let [name, output, paper, seconds] = f[..] else {
                bail!("{} line {}: a stage is NAME, OUTPUT, PAPER, SECONDS separated by tabs", path.display(), i + 1)
            };
            let seconds =
                seconds.parse().with_context(|| format!("{} line {}: seconds `{seconds}`", path.display(), i + 1))?;
            Ok(Stage { name: name.into(), output: output.into(), paper: paper.into(), seconds })
        })
        .collect()
}

/// The table a newcomer reads first.
pub fn stages_table(stages: &[Stage]) -> String {
    let cell = |s: &str| s.replace('|', "\\|");
    let mut md = String::from("| stage | headline | paper | goal | wall |\n|---|---|---|---|---:|\n");
    for s in stages {
        let h = crate::headline::headline(&s.output);
        md += &format!(
            "| {} | {} | {} | {} | {:.0} s |\n",
            cell(&s.name),
            cell(&h.figure),
            cell(&s.paper),
            h.goal,
            s.seconds
        );
    }
    let total: f64 = stages.iter().map(|s| s.seconds).sum();
    md += &format!("| all stages | | | | {:.1} min |\n", total / 60.0);
    md
}

/// The report's Markdown; also written to `out`.
pub fn report(title: &str, sections: &[Section], out: &Path) -> Result<String> {
    report_with_stages(title, None, sections, out)
}

/// `report`, opening with the stages' table when a stages file is given.
pub fn report_with_stages(title: &str, stages: Option<&Path>, sections: &[Section], out: &Path) -> Result<String> {
    let mut md = format!("# {title}\n");
    if let Some(path) = stages {
        md += &format!("\n{}\nEach stage's output follows.\n", stages_table(&read_stages(path)?));
    }
    for s in sections {
        if !s.path.exists() {
            bail!("section `{}`: {} does not exist (did its stage run?)", s.title, s.path.display());
        }
        md += &format!("\n## {}\n\n", s.title);
        if s.path.extension().is_some_and(|e| e == "png") {
            md += &format!("![{}]({})\n", s.title, link(&s.path, out));
        } else {
            let text = std::fs::read_to_string(&s.path).with_context(|| format!("section `{}`", s.title))?;
            md += &format!("From `{}`:\n\n```text\n{}\n```\n", s.path.display(), text.trim_end());
        }
    }
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(out, &md).with_context(|| format!("writing {}", out.display()))?;
    Ok(md)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn texts_are_fenced_images_linked_beside_the_report_and_a_missing_stage_named() {
        let dir = tempfile::tempdir().unwrap();
        let (txt, png) = (dir.path().join("eval.txt"), dir.path().join("plots/curve.png"));
        std::fs::write(&txt, "success 190 of 200\n").unwrap();
        std::fs::create_dir_all(png.parent().unwrap()).unwrap();
        std::fs::write(&png, b"\x89PNG").unwrap();
        let out = dir.path().join("REPORT.md");
        let sections = [
            parse_section(&format!("Policy evaluation={}", txt.display())).unwrap(),
            parse_section(&format!("Curve={}", png.display())).unwrap(),
        ];
        let md = report("make run", &sections, &out).unwrap();
        assert!(md.contains("## Policy evaluation") && md.contains("```text\nsuccess 190 of 200\n```"), "{md}");
        assert!(md.contains("![Curve](plots/curve.png)"), "{md}");
        assert_eq!(std::fs::read_to_string(&out).unwrap(), md);
        let gone = parse_section("Sine=/nonexistent/sine.txt").unwrap();
        let e = report("make run", &[gone], &out).unwrap_err().to_string();
        assert!(e.contains("`Sine`") && e.contains("/nonexistent/sine.txt"), "{e}");
        assert!(parse_section("no-equals").is_err());
    }

    #[test]
    fn the_stages_table_opens_the_report_with_each_stages_headline_and_time() {
        let dir = tempfile::tempdir().unwrap();
        let eval = dir.path().join("walk.txt");
        std::fs::write(&eval, "walk_flat\n  goal: >= 95 %: met (100.0 %, 0.0654)\n").unwrap();
        let tsv = dir.path().join("stages.tsv");
        std::fs::write(
            &tsv,
            format!("Walking check\t{}\t-\t12.5\nCurves\t{}/none.png\t-\t1.0\n", eval.display(), dir.path().display()),
        )
        .unwrap();
        let out = dir.path().join("REPORT.md");
        let md = report_with_stages(
            "make run",
            Some(&tsv),
            &[parse_section(&format!("Walk={}", eval.display())).unwrap()],
            &out,
        )
        .unwrap();
        let table = md.split("## Walk").next().unwrap();
        assert!(table.contains("| Walking check | walk_flat 100.0 %, 0.0654 | - | met | 12 s |"), "{md}");
        assert!(table.contains("| Curves | - | - | - | 1 s |"), "{md}");
        std::fs::write(&tsv, "only two\tfields\n").unwrap();
        let e = read_stages(&tsv).unwrap_err().to_string();
        assert!(e.contains("line 1") && e.contains("tabs"), "{e}");
    }
}
