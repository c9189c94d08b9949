//! Ground truth: which reference frames show the place a query frame shows.
//!
//! Three sources: frame alignment (Gardens Point, Nordland: frame *i* of one traversal is frame
//! *i* of the other, within a tolerance), a CSV of matches (`query,reference`, one row per
//! matching pair, header line first; what the generator writes), and RTAB-Map's
//! `samples_GT.bmp` (an 8-bit image, row = query frame, column = reference frame, white =
//! match). Frame indices are 0-based positions in the traversal's natural file order.

use std::path::Path;

use crate::error::{Error, Result, io};

/// For each query frame, its matching reference frames, sorted by query.
///
/// A query with an empty list is known to match nothing (a first visit, RTAB-Map's rows 0–39);
/// a query absent from the list is not covered by this ground truth (a CSV names only queries
/// that match something).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct GroundTruth {
    pub matches: Vec<(u32, Vec<u32>)>,
}

impl GroundTruth {
    /// Frame-aligned traversals: query `i` matches references `i − tolerance ..= i + tolerance`
    /// that exist.
    pub fn aligned(query_frames: u32, reference_frames: u32, tolerance: u32) -> GroundTruth {
        let matches = (0..query_frames)
            .map(|q| {
                let lo = q.saturating_sub(tolerance);
                let hi = q
                    .saturating_add(tolerance)
                    .min(reference_frames.saturating_sub(1));
                let refs = if reference_frames == 0 || lo > hi {
                    Vec::new()
                } else {
                    (lo..=hi).collect()
                };
                (q, refs)
            })
            .collect();
        GroundTruth { matches }
    }

    /// The matches of a query frame, if the ground truth covers it.
    pub fn references(&self, query: u32) -> Option<&[u32]> {
        self.matches
            .binary_search_by_key(&query, |(q, _)| *q)
            .ok()
            .map(|i| self.matches[i].1.as_slice())
    }

    pub fn is_match(&self, query: u32, reference: u32) -> bool {
        self.references(query)
            .is_some_and(|r| r.binary_search(&reference).is_ok())
    }

    /// Number of queries covered.
    pub fn len(&self) -> usize {
        self.matches.len()
    }

    pub fn is_empty(&self) -> bool {
        self.matches.is_empty()
    }

    /// Every matching (query, reference) pair.
    pub fn pairs(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        self.matches
            .iter()
            .flat_map(|(q, refs)| refs.iter().map(move |r| (*q, *r)))
    }

    /// From (query, reference) pairs in any order; duplicates collapse.
    pub fn from_pairs(pairs: impl IntoIterator<Item = (u32, u32)>) -> GroundTruth {
        let mut v: Vec<(u32, u32)> = pairs.into_iter().collect();
        v.sort_unstable();
        v.dedup();
        let mut matches: Vec<(u32, Vec<u32>)> = Vec::new();
        for (q, r) in v {
            match matches.last_mut() {
                Some((lq, refs)) if *lq == q => refs.push(r),
                _ => matches.push((q, vec![r])),
            }
        }
        GroundTruth { matches }
    }

    /// The CSV text: `query,reference` header, one row per pair.
    pub fn to_csv(&self) -> String {
        let mut s = String::from("query,reference\n");
        for (q, r) in self.pairs() {
            s.push_str(&format!("{q},{r}\n"));
        }
        s
    }

    /// Writes the CSV atomically.
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        crate::mcap_out::write_atomic(path, self.to_csv().as_bytes())
    }

    /// Reads a matches CSV (see [`GroundTruth::parse_csv`]).
    pub fn read_csv(path: &Path) -> Result<GroundTruth> {
        let text = std::fs::read_to_string(path).map_err(io(path))?;
        GroundTruth::parse_csv(&text, path)
    }

    /// Parses a matches CSV: a header naming `query` and `reference` columns (any order, other
    /// columns ignored, case-insensitive), then one row of 0-based frame indices per matching
    /// pair. Blank lines and lines starting with `#` are skipped.
    pub fn parse_csv(text: &str, origin: &Path) -> Result<GroundTruth> {
        let err = |line: usize, problem: String| Error::Csv {
            path: origin.to_path_buf(),
            line,
            problem,
        };
        let mut lines = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
        let Some((hl, header)) = lines.next() else {
            return Err(err(
                1,
                "empty file; expected a `query,reference` header and one row per match".into(),
            ));
        };
        let cols: Vec<String> = header
            .split(',')
            .map(|c| c.trim().trim_start_matches('\u{feff}').to_ascii_lowercase())
            .collect();
        let find = |name: &str| cols.iter().position(|c| c == name);
        let (Some(qi), Some(ri)) = (find("query"), find("reference")) else {
            return Err(err(
                hl + 1,
                format!(
                    "header `{}` lacks a `query` and a `reference` column; expected e.g. `query,reference`",
                    header.trim()
                ),
            ));
        };
        let mut pairs = Vec::new();
        for (ln, line) in lines {
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            let get = |i: usize, name: &str| -> Result<u32> {
                let f = fields.get(i).ok_or_else(|| {
                    err(
                        ln + 1,
                        format!("missing `{name}` column (row has {} fields)", fields.len()),
                    )
                })?;
                f.parse::<u32>().map_err(|_| {
                    err(
                        ln + 1,
                        format!("`{name}` is `{f}`, expected a 0-based frame index"),
                    )
                })
            };
            pairs.push((get(qi, "query")?, get(ri, "reference")?));
        }
        Ok(GroundTruth::from_pairs(pairs))
    }

    /// Reads a ground-truth BMP (see [`GroundTruth::parse_bmp`]).
    pub fn read_bmp(path: &Path) -> Result<GroundTruth> {
        let bytes = std::fs::read(path).map_err(io(path))?;
        GroundTruth::parse_bmp(&bytes, path)
    }

    /// Parses an uncompressed BMP (1, 8, 24 or 32 bits per pixel) as a match matrix: row =
    /// query frame from the top, column = reference frame, a pixel brighter than 127 = match.
    /// Every row becomes a query, with an empty list where it matches nothing.
    pub fn parse_bmp(bytes: &[u8], origin: &Path) -> Result<GroundTruth> {
        let (w, h, grey) = decode_bmp(bytes).map_err(|problem| Error::Bmp {
            path: origin.to_path_buf(),
            problem,
        })?;
        let matches = (0..h)
            .map(|r| {
                let row = &grey[r * w..(r + 1) * w];
                (
                    r as u32,
                    row.iter()
                        .enumerate()
                        .filter(|(_, v)| **v > 127)
                        .map(|(c, _)| c as u32)
                        .collect(),
                )
            })
            .collect();
        Ok(GroundTruth { matches })
    }
}

fn u16_at(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_le_bytes(b.get(at..at + 2)?.try_into().ok()?))
}

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

/// Width, height and grey values (top row first) of a BMP.
fn decode_bmp(b: &[u8]) -> std::result::Result<(usize, usize, Vec<u8>), String> {
    if b.get(0..2) != Some(b"BM") {
        return Err("no `BM` signature".into());
    }
    let short = || "file too short for its header".to_string();
    let data_at = u32_at(b, 10).ok_or_else(short)? as usize;
    let dib = u32_at(b, 14).ok_or_else(short)? as usize;
    if dib < 40 {
        return Err(format!(
            "header size {dib} (OS/2 BMP); expected a Windows BMP (40 bytes or more)"
        ));
    }
    let width = u32_at(b, 18).ok_or_else(short)? as i32;
    let height = u32_at(b, 22).ok_or_else(short)? as i32;
    let bpp = u16_at(b, 28).ok_or_else(short)?;
    let compression = u32_at(b, 30).ok_or_else(short)?;
    let colours_used = u32_at(b, 46).ok_or_else(short)?;
    if compression != 0 && !(compression == 3 && bpp == 32) {
        return Err(format!(
            "compression {compression}; expected uncompressed (0)"
        ));
    }
    if width <= 0 || height == 0 || width > 100_000 || height.unsigned_abs() > 100_000 {
        return Err(format!("size {width}×{height}"));
    }
    let w = width as usize;
    let h = height.unsigned_abs() as usize;
    let palette_len = if bpp <= 8 {
        if colours_used == 0 {
            1usize << bpp
        } else {
            colours_used as usize
        }
    } else {
        0
    };
    let palette: Vec<u8> = (0..palette_len)
        .map(|i| {
            let at = 14 + dib + 4 * i;
            let (bl, g, r) = (
                *b.get(at).unwrap_or(&0),
                *b.get(at + 1).unwrap_or(&0),
                *b.get(at + 2).unwrap_or(&0),
            );
            ((u16::from(bl) + u16::from(g) + u16::from(r)) / 3) as u8
        })
        .collect();
    let stride = (usize::from(bpp) * w).div_ceil(32) * 4;
    let mut grey = vec![0u8; w * h];
    for row in 0..h {
        // Positive height: rows are stored bottom-up.
        let src = if height > 0 { h - 1 - row } else { row };
        let start = data_at + src * stride;
        let line = b
            .get(start..start + stride)
            .ok_or_else(|| format!("pixel data ends before row {row} of {h}"))?;
        for x in 0..w {
            let v = match bpp {
                1 => {
                    let idx = (line[x / 8] >> (7 - x % 8)) & 1;
                    *palette.get(usize::from(idx)).unwrap_or(&(idx * 255))
                }
                8 => *palette.get(usize::from(line[x])).unwrap_or(&line[x]),
                24 | 32 => {
                    let k = x * usize::from(bpp / 8);
                    ((u16::from(line[k]) + u16::from(line[k + 1]) + u16::from(line[k + 2])) / 3)
                        as u8
                }
                _ => return Err(format!("{bpp} bits per pixel; expected 1, 8, 24 or 32")),
            };
            grey[row * w + x] = v;
        }
    }
    Ok((w, h, grey))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_round_trip_and_errors() {
        let gt = GroundTruth::from_pairs([(3, 1), (0, 0), (3, 2), (0, 0)]);
        assert_eq!(gt.matches, vec![(0, vec![0]), (3, vec![1, 2])]);
        let csv = gt.to_csv();
        assert_eq!(csv, "query,reference\n0,0\n3,1\n3,2\n");
        assert_eq!(GroundTruth::parse_csv(&csv, Path::new("x")).unwrap(), gt);
        // Column order and extra columns do not matter.
        let other = GroundTruth::parse_csv(
            "# made by hand\nreference, note ,Query\n1,a,3\n2,b,3\n\n0,c,0\n",
            Path::new("x"),
        )
        .unwrap();
        assert_eq!(other, gt);
        let e = GroundTruth::parse_csv("q,r\n1,2\n", Path::new("gt.csv"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("gt.csv:1") && e.contains("query"), "{e}");
        let e = GroundTruth::parse_csv("query,reference\n1,x\n", Path::new("gt.csv"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("gt.csv:2") && e.contains("`reference` is `x`"),
            "{e}"
        );
    }

    #[test]
    fn aligned_clips_at_the_ends() {
        let gt = GroundTruth::aligned(5, 4, 2);
        assert_eq!(gt.references(0), Some(&[0, 1, 2][..]));
        assert_eq!(gt.references(4), Some(&[2, 3][..]));
        assert!(gt.is_match(2, 4 - 1) && !gt.is_match(0, 3));
        assert_eq!(gt.references(9), None);
    }

    #[test]
    fn bmp_8_bit_bottom_up() {
        // 3×2 image, 8-bit grey palette, bottom-up: top row (query 0) = [0, 255, 0].
        let mut b = Vec::new();
        let palette = 256 * 4;
        let stride = 4;
        let data_at = 14 + 40 + palette;
        b.extend_from_slice(b"BM");
        b.extend_from_slice(&((data_at + 2 * stride) as u32).to_le_bytes());
        b.extend_from_slice(&[0; 4]);
        b.extend_from_slice(&(data_at as u32).to_le_bytes());
        b.extend_from_slice(&40u32.to_le_bytes());
        b.extend_from_slice(&3i32.to_le_bytes());
        b.extend_from_slice(&2i32.to_le_bytes());
        b.extend_from_slice(&1u16.to_le_bytes());
        b.extend_from_slice(&8u16.to_le_bytes());
        b.extend_from_slice(&[0; 16]);
        b.extend_from_slice(&256u32.to_le_bytes());
        b.extend_from_slice(&[0; 4]);
        for i in 0..=255u8 {
            b.extend_from_slice(&[i, i, i, 0]);
        }
        b.extend_from_slice(&[255, 0, 255, 0]); // bottom row = query 1
        b.extend_from_slice(&[0, 255, 0, 0]); // top row = query 0
        let gt = GroundTruth::parse_bmp(&b, Path::new("t.bmp")).unwrap();
        assert_eq!(gt.matches, vec![(0, vec![1]), (1, vec![0, 2])]);
        let e = GroundTruth::parse_bmp(b"GIF89a", Path::new("t.bmp"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("t.bmp") && e.contains("BM"), "{e}");
    }
}
