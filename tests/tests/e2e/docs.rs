//! The documentation a user follows: every relative link of `README.md`, `docs/`, and the
//! crates' READMEs reaches a file of the repository (and a heading of it, for `#anchor`s), and
//! every `cargo bench -p CRATE --bench NAME` it shows names a bench that exists, and every
//! repository path it quotes (`pipeline/kernels/src/fusion.rs`) is there.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// The Markdown files a user reads: the READMEs beside the code and the pages of `docs/`.
fn pages(root: &Path) -> Vec<PathBuf> {
    let mut out = vec![
        root.join("README.md"),
        root.join("python/README.md"),
        root.join("fuzz/README.md"),
    ];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(root.join("docs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "md"))
        .collect();
    docs.sort();
    out.extend(docs);
    out
}

/// The text of a page outside its fenced code blocks, line by line (number, text).
fn prose(text: &str) -> Vec<(usize, &str)> {
    let mut fenced = false;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
        } else if !fenced {
            out.push((i + 1, line));
        }
    }
    out
}

/// The `(target)` of every `[text](target)` on a line.
fn link_targets(line: &str) -> Vec<&str> {
    let mut out = Vec::new();
    let mut rest = line;
    while let Some(at) = rest.find("](") {
        let after = &rest[at + 2..];
        match after.find(')') {
            Some(end) => {
                out.push(&after[..end]);
                rest = &after[end..];
            }
            None => break,
        }
    }
    out
}

/// GitHub's anchor of a heading: lower case, letters, digits, `-` and `_` kept, spaces to `-`,
/// everything else dropped; a repeated anchor gets `-1`, `-2`, ….
fn anchors(text: &str) -> BTreeSet<String> {
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    let mut out = BTreeSet::new();
    for (_, line) in prose(text) {
        let Some(title) = line.strip_prefix('#') else {
            continue;
        };
        let title = title.trim_start_matches('#').trim();
        let slug: String = title
            .chars()
            .flat_map(char::to_lowercase)
            .filter(|c| c.is_alphanumeric() || *c == '-' || *c == '_' || *c == ' ')
            .map(|c| if c == ' ' { '-' } else { c })
            .collect();
        let n = seen.entry(slug.clone()).or_insert(0);
        out.insert(if *n == 0 {
            slug.clone()
        } else {
            format!("{slug}-{n}")
        });
        *n += 1;
    }
    out
}

#[test]
fn every_relative_link_of_the_documentation_reaches_its_file_and_heading() {
    let root = root();
    let mut broken = Vec::new();
    for page in pages(&root) {
        let text = std::fs::read_to_string(&page).unwrap();
        let dir = page.parent().unwrap();
        for (n, line) in prose(&text) {
            for target in link_targets(line) {
                if target.contains("://") || target.starts_with("mailto:") {
                    continue;
                }
                let (path, anchor) = match target.split_once('#') {
                    Some((p, a)) => (p, Some(a)),
                    None => (target, None),
                };
                let file = if path.is_empty() {
                    page.clone()
                } else {
                    dir.join(path)
                };
                let at = format!(
                    "{}:{n}: ({target})",
                    page.strip_prefix(&root).unwrap().display()
                );
                if !file.exists() {
                    broken.push(format!("{at}: no file {}", file.display()));
                    continue;
                }
                if let Some(anchor) = anchor {
                    let known = anchors(&std::fs::read_to_string(&file).unwrap_or_default());
                    if !known.contains(anchor) {
                        broken.push(format!("{at}: no heading #{anchor} there"));
                    }
                }
            }
        }
    }
    assert!(broken.is_empty(), "broken links:\n{}", broken.join("\n"));
}

/// Every workspace package's benches: package name → bench names (`[[bench]]` entries and
/// `benches/*.rs` files).
fn benches(root: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let workspace: toml::Table =
        toml::from_str(&std::fs::read_to_string(root.join("Cargo.toml")).unwrap()).unwrap();
    let members = workspace["workspace"]["members"].as_array().unwrap();
    let mut out = BTreeMap::new();
    for m in members {
        let dir = root.join(m.as_str().unwrap());
        let manifest: toml::Table =
            toml::from_str(&std::fs::read_to_string(dir.join("Cargo.toml")).unwrap()).unwrap();
        let name = manifest["package"]["name"].as_str().unwrap().to_owned();
        let mut names = BTreeSet::new();
        for b in manifest
            .get("bench")
            .and_then(|b| b.as_array())
            .into_iter()
            .flatten()
        {
            names.insert(b["name"].as_str().unwrap().to_owned());
        }
        if let Ok(files) = std::fs::read_dir(dir.join("benches")) {
            for f in files {
                let p = f.unwrap().path();
                if p.extension().is_some_and(|x| x == "rs") {
                    names.insert(p.file_stem().unwrap().to_string_lossy().into_owned());
                }
            }
        }
        out.insert(name, names);
    }
    out
}

#[test]
fn every_bench_command_of_the_documentation_names_a_bench_that_exists() {
    let root = root();
    let benches = benches(&root);
    let mut stale = Vec::new();
    for page in pages(&root) {
        let text = std::fs::read_to_string(&page).unwrap();
        let at = page.strip_prefix(&root).unwrap().display().to_string();
        // The words of the page, a command wrapped over two lines included.
        let words: Vec<&str> = text
            .split(|c: char| c.is_whitespace() || "`,()".contains(c))
            .filter(|w| !w.is_empty())
            .collect();
        for (i, w) in words.iter().enumerate() {
            // `cargo bench -p CRATE`, or `-p CRATE --bench NAME` in a list of them.
            let Some(krate) = words.get(i + 1) else {
                continue;
            };
            let named = words.get(i + 2) == Some(&"--bench");
            if *w != "-p" || !(named || (i > 0 && words[i - 1] == "bench")) {
                continue;
            }
            let Some(known) = benches.get(*krate) else {
                stale.push(format!("{at}: `-p {krate}`: no such package"));
                continue;
            };
            if named {
                let bench = words.get(i + 3).copied().unwrap_or_default();
                let bench = bench.trim_end_matches(['.', ';', ':']);
                if !known.contains(bench) {
                    stale.push(format!(
                        "{at}: package {krate} has no bench {bench} (it has {known:?})"
                    ));
                }
            }
        }
    }
    assert!(
        stale.is_empty(),
        "stale bench commands:\n{}",
        stale.join("\n")
    );
}

/// The repository's top-level folders: a quoted word starting with one of them is a path.
const TOP_LEVEL: &[&str] = &[
    "schemas/",
    "stages/",
    "pipeline/",
    "datasets/",
    "tests/",
    "fuzz/",
    "python/",
    "examples/",
    "docs/",
    ".ci/",
];

#[test]
fn every_repository_path_the_documentation_quotes_exists() {
    let root = root();
    let mut stale = Vec::new();
    for page in pages(&root) {
        let text = std::fs::read_to_string(&page).unwrap();
        for (n, line) in text.lines().enumerate() {
            for (i, quoted) in line.split('`').enumerate() {
                // Odd pieces are inside backticks; a path is one word, without placeholders.
                let path = quoted.split(':').next().unwrap_or_default();
                let path = path.trim_end_matches(['.', ',']);
                if i % 2 == 0
                    || path.contains(char::is_whitespace)
                    || path.contains(['*', '<', '{', '…'])
                    || !TOP_LEVEL.iter().any(|t| path.starts_with(t))
                {
                    continue;
                }
                if !root.join(path).exists() {
                    stale.push(format!(
                        "{}:{}: `{quoted}` is not in the repository",
                        page.strip_prefix(&root).unwrap().display(),
                        n + 1
                    ));
                }
            }
        }
    }
    assert!(stale.is_empty(), "stale paths:\n{}", stale.join("\n"));
}
