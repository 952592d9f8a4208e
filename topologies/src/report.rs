//! `dmcm report`: one Markdown file from the outputs of a run's stages (`make run`):
//! each text output as a fenced block under its title, each PNG as an image beside the
//! report. A missing output is an error that names it, so a report never hides a stage
//! that did not run.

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

/// The report's Markdown; also written to `out`.
pub fn report(title: &str, sections: &[Section], out: &Path) -> Result<String> {
    let mut md = format!("# {title}\n");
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
}
