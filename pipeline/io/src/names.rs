//! File names made from names users choose (traversals, queries, dataset folders).
//!
//! A traversal name is any string: `n 1`, `n_1`, `夜`, `bag:/camera/image`. Where it becomes
//! part of a file name, the name must stay readable and two names must never give one file
//! (a report's figure of one query traversal overwriting another's). A name made only of
//! ASCII letters, digits, `-`, `_` and `.` (and not starting with `.`) is used as it is, so
//! the usual names keep their files; any other name becomes a readable slug of it (every
//! other character `_`) followed by `~` and 8 hex digits of the BLAKE3 hash of the exact
//! name. `~` never appears in a name used as it is, so the two kinds cannot meet, and two
//! different names with one slug differ in their hashes.

use std::collections::BTreeMap;

/// Longest slug kept before the hash (file names are limited to 255 bytes).
const MAX_SLUG: usize = 96;

fn plain(c: char) -> bool {
    c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.')
}

/// `name` as a part of a file name, distinct for distinct names (see the module doc).
pub fn file_part(name: &str) -> String {
    if !name.is_empty()
        && !name.starts_with('.')
        && name.len() <= MAX_SLUG
        && name.chars().all(plain)
    {
        return name.to_owned();
    }
    let slug: String = name
        .chars()
        .map(|c| if plain(c) { c } else { '_' })
        .skip_while(|c| *c == '.')
        .take(MAX_SLUG)
        .collect();
    let hash = blake3::hash(name.as_bytes()).to_hex();
    format!("{slug}~{}", &hash.as_str()[..8])
}

/// Names for `sources` (in order) made with `clean` (which may lose what tells two sources
/// apart, e.g. by replacing characters a traversal name cannot hold), with every name that
/// would be shared by several sources told apart by `~` and a hash of its exact source.
pub fn distinct(sources: &[String], clean: impl Fn(&str) -> String) -> Vec<String> {
    let cleaned: Vec<String> = sources.iter().map(|s| clean(s)).collect();
    let mut count: BTreeMap<&str, usize> = BTreeMap::new();
    for c in &cleaned {
        *count.entry(c.as_str()).or_default() += 1;
    }
    cleaned
        .iter()
        .zip(sources)
        .map(|(c, s)| {
            if count.get(c.as_str()).copied().unwrap_or(0) > 1 {
                let hash = blake3::hash(s.as_bytes()).to_hex();
                format!("{c}~{}", &hash.as_str()[..8])
            } else {
                c.clone()
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn usual_names_stay_and_names_that_differ_give_different_parts() {
        for n in ["day_left", "night-right", "t3", "a.b"] {
            assert_eq!(file_part(n), n);
        }
        let names = [
            "n 1",
            "n_1",
            "n/1",
            "n:1",
            "夜",
            "昼",
            "",
            ".",
            "..",
            ".hidden",
            "hidden",
            "a~b",
            "a_b",
            "bag:/camera/image",
            "bag:_camera_image",
        ];
        let parts: Vec<String> = names.iter().map(|n| file_part(n)).collect();
        let mut unique = parts.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), parts.len(), "{parts:?}");
        for p in &parts {
            assert!(
                !p.is_empty() && !p.starts_with('.') && !p.contains('/'),
                "{p}"
            );
            assert!(p.chars().all(|c| plain(c) || c == '~'), "{p}");
        }
        assert!(file_part("n 1").starts_with("n_1~"), "readable");
        let long = "x".repeat(300) + " ";
        assert!(file_part(&long).len() < 120);
    }

    #[test]
    fn distinct_keeps_names_unless_two_would_meet() {
        let clean = |s: &str| s.replace([' ', ':'], "_");
        let out = distinct(
            &["a".into(), "n 1".into(), "n_1".into(), "x:y".into()],
            clean,
        );
        assert_eq!(out[0], "a");
        assert_eq!(out[3], "x_y");
        assert!(out[1].starts_with("n_1~") && out[2].starts_with("n_1~") && out[1] != out[2]);
    }
}
