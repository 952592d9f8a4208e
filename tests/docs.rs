//! The documents are checked, not hoped: every relative link and anchor in the Markdown
//! files resolves, every `dmcm` command the README and the guides quote names real
//! subcommands and flags (their `--help`), and no help text names an issue number.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The project's Markdown files: build outputs, set-up and run outputs left out.
fn markdown_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if path.is_dir() {
            if !["target", ".git", ".deps", "out", "node_modules"].contains(&name.as_str()) {
                markdown_files(&path, out);
            }
        } else if name.ends_with(".md") && name != "REPORT.md" {
            // A kept REPORT.md is `make run`'s output as written, its links into out/.
            out.push(path);
        }
    }
}

/// GitHub's anchor for a heading: lower case, punctuation dropped, spaces as hyphens.
fn slug(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect()
}

/// The lines outside fenced code blocks.
fn prose(text: &str) -> Vec<(usize, &str)> {
    let mut fenced = false;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            continue;
        }
        if !fenced {
            out.push((i + 1, line));
        }
    }
    out
}

/// Every anchor a file's headings make (a repeated heading gets `-1`, `-2`, ...).
fn anchors(text: &str) -> BTreeSet<String> {
    let mut seen: HashMap<String, usize> = HashMap::new();
    let mut out = BTreeSet::new();
    for (_, line) in prose(text) {
        let Some(h) = line.strip_prefix('#') else { continue };
        let s = slug(h.trim_start_matches('#'));
        let n = seen.entry(s.clone()).or_insert(0);
        out.insert(if *n == 0 { s.clone() } else { format!("{s}-{n}") });
        *n += 1;
    }
    out
}

/// The link targets of a line, inline code left out.
fn links(line: &str) -> Vec<String> {
    let mut text = String::new();
    for (i, part) in line.split('`').enumerate() {
        if i % 2 == 0 {
            text.push_str(part);
        }
    }
    let mut out = Vec::new();
    let mut rest = text.as_str();
    while let Some(at) = rest.find("](") {
        let after = &rest[at + 2..];
        let Some(end) = after.find(')') else { break };
        out.push(after[..end].to_string());
        rest = &after[end..];
    }
    out
}

#[test]
fn every_relative_link_and_anchor_in_the_markdown_resolves() {
    let mut files = Vec::new();
    markdown_files(&root(), &mut files);
    assert!(files.len() > 10, "{files:?}");
    let mut broken = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        for (n, line) in prose(&text) {
            for target in links(line) {
                if target.contains("://") || target.starts_with("mailto:") {
                    continue;
                }
                let (path, anchor) = target.split_once('#').unwrap_or((&target, ""));
                let dest = if path.is_empty() { file.clone() } else { file.parent().unwrap().join(path) };
                let at = format!("{}:{n}: {target}", file.strip_prefix(root()).unwrap().display());
                if !dest.exists() {
                    broken.push(format!("{at} (no such file)"));
                } else if !anchor.is_empty() {
                    let dest_text = std::fs::read_to_string(&dest).unwrap_or_default();
                    if !anchors(&dest_text).contains(anchor) {
                        broken.push(format!("{at} (no such heading)"));
                    }
                }
            }
        }
    }
    assert!(broken.is_empty(), "{} broken links:\n{}", broken.len(), broken.join("\n"));
}

fn dmcm(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_dmcm")).args(args).output().unwrap();
    (out.status.success(), format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)))
}

/// The subcommand names a `--help` lists under "Commands:".
fn subcommands(help: &str) -> Vec<String> {
    help.lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next().map(str::to_string))
        .filter(|c| c != "help")
        .collect()
}

/// The `dmcm ...` commands a Markdown file quotes: lines of its shell blocks (with their
/// continuations joined, comments dropped) and inline code.
fn quoted_commands(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut in_sh = false;
    let mut joined = String::new();
    for line in text.lines() {
        let t = line.trim_start();
        if t.starts_with("```") {
            in_sh = !in_sh && t == "```sh";
            continue;
        }
        if in_sh {
            let code = t.split(" #").next().unwrap_or("").trim_end();
            match code.strip_suffix('\\') {
                Some(head) => joined.push_str(head),
                None => {
                    joined.push_str(code);
                    out.push(std::mem::take(&mut joined));
                }
            }
        } else {
            for (i, part) in line.split('`').enumerate() {
                if i % 2 == 1 {
                    out.push(part.to_string());
                }
            }
        }
    }
    out.into_iter().map(|c| c.trim().to_string()).filter(|c| c.starts_with("dmcm ")).collect()
}

#[test]
fn every_command_the_readme_and_guides_quote_names_real_subcommands_and_flags() {
    let mut files = vec![root().join("README.md")];
    for e in std::fs::read_dir(root().join("docs")).unwrap() {
        files.push(e.unwrap().path());
    }
    let (ok, top) = dmcm(&["--help"]);
    assert!(ok, "{top}");
    let mut helps: HashMap<Vec<String>, String> = HashMap::new();
    let mut checked = 0;
    let mut wrong = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        for command in quoted_commands(&text) {
            let words: Vec<&str> = command.split_whitespace().skip(1).collect();
            // The subcommand path: each word that the help above it lists.
            let mut path: Vec<String> = Vec::new();
            let mut listed = subcommands(&top);
            for w in &words {
                if !listed.iter().any(|c| c == w) {
                    break;
                }
                path.push(w.to_string());
                let help = helps.entry(path.clone()).or_insert_with(|| {
                    let mut args: Vec<&str> = path.iter().map(String::as_str).collect();
                    args.push("--help");
                    dmcm(&args).1
                });
                listed = subcommands(help);
            }
            let name = file.file_name().unwrap().to_string_lossy().into_owned();
            // `dmcm <command> --help`: a placeholder, not a command.
            if words.first().is_some_and(|w| w.starts_with('<')) {
                continue;
            }
            if path.is_empty() {
                wrong.push(format!("{name}: `{command}`: no such subcommand"));
                continue;
            }
            if !listed.is_empty()
                && words.get(path.len()).is_some_and(|w| w.chars().all(|c| c.is_ascii_lowercase() || c == '-'))
            {
                wrong.push(format!(
                    "{name}: `{command}`: `{}` is not a subcommand of `dmcm {}`",
                    words[path.len()],
                    path.join(" ")
                ));
            }
            let help = &helps[&path];
            for flag in words.iter().filter(|w| w.starts_with("--")) {
                let flag = flag.split('=').next().unwrap().trim_end_matches(|c: char| !c.is_alphanumeric());
                if !help.contains(&format!("{flag} "))
                    && !help.contains(&format!("{flag}\n"))
                    && !help.contains(&format!("{flag},"))
                {
                    wrong.push(format!("{name}: `{command}`: `dmcm {}` has no {flag}", path.join(" ")));
                }
            }
            checked += 1;
        }
    }
    assert!(checked >= 20, "only {checked} quoted commands found");
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}

#[test]
fn no_help_text_names_an_issue_number() {
    let mut queue: Vec<Vec<String>> = vec![vec![]];
    let mut seen = 0;
    let mut found = Vec::new();
    while let Some(path) = queue.pop() {
        let mut args: Vec<&str> = path.iter().map(String::as_str).collect();
        args.push("--help");
        let (ok, help) = dmcm(&args);
        assert!(ok, "dmcm {} --help: {help}", path.join(" "));
        seen += 1;
        let lower = help.to_lowercase();
        let mut rest = lower.as_str();
        while let Some(at) = rest.find("issue ") {
            let after = &rest[at + 6..];
            if after.starts_with(|c: char| c.is_ascii_digit()) {
                found.push(format!("dmcm {}: ...{}...", path.join(" "), &rest[at..(at + 12).min(rest.len())]));
            }
            rest = after;
        }
        for sub in subcommands(&help) {
            let mut next = path.clone();
            next.push(sub);
            queue.push(next);
        }
    }
    assert!(seen > 30, "only {seen} help texts");
    assert!(found.is_empty(), "{}", found.join("\n"));
}
