//! The per-process memory budget for frames being decoded and processed.
//!
//! Every stage that turns a frame into pixels (decode's verification, keypoints, histograms,
//! drawings, the report's thumbnails) runs on all worker threads at once, and the memory one
//! frame takes grows with its pixels: a 64-megapixel JPEG needs about 770 MB to decode and
//! detect keypoints in. Without a bound, memory would multiply with the thread count. Each frame
//! therefore [`reserve`]s what it will need (estimated from its header, before any pixel is
//! decoded) from one budget shared by the whole process, and waits while other frames hold it;
//! a frame that needs more than the whole budget is refused with an error naming the need and
//! the budget. The budget is [`DEFAULT_BUDGET`] unless [`set_budget`] chose another before the
//! first frame (the `larc` command's `--memory-budget`).
//!
//! A thread holds at most one reservation at a time and nothing it does while holding one waits
//! for another thread's reservation, so waiting cannot deadlock: every holder finishes its frame
//! and gives its share back.

use std::sync::{Condvar, Mutex, OnceLock};

use crate::error::{Result, SchemaError};

/// The default budget: 2 GiB for all frames in flight at once.
pub const DEFAULT_BUDGET: u64 = 2 << 30;

struct Budget {
    total: u64,
    used: Mutex<u64>,
    freed: Condvar,
}

static BUDGET: OnceLock<Budget> = OnceLock::new();
static CHOSEN: OnceLock<u64> = OnceLock::new();

fn budget() -> &'static Budget {
    BUDGET.get_or_init(|| Budget {
        total: CHOSEN.get().copied().unwrap_or(DEFAULT_BUDGET),
        used: Mutex::new(0),
        freed: Condvar::new(),
    })
}

/// Sets the process's budget in bytes. Only the first call before any frame is reserved
/// counts; returns whether this one did.
pub fn set_budget(bytes: u64) -> bool {
    BUDGET.get().is_none() && CHOSEN.set(bytes.max(1)).is_ok()
}

/// The process's budget in bytes.
pub fn total() -> u64 {
    budget().total
}

/// Bytes reserved right now (for tests and progress notes).
pub fn in_use() -> u64 {
    *budget().used.lock().unwrap_or_else(|e| e.into_inner())
}

/// A share of the budget, given back when dropped.
#[derive(Debug)]
#[must_use = "the share is given back when the reservation is dropped"]
pub struct Reservation {
    bytes: u64,
}

impl Reservation {
    /// The bytes this reservation holds.
    pub fn bytes(&self) -> u64 {
        self.bytes
    }
}

impl Drop for Reservation {
    fn drop(&mut self) {
        let b = budget();
        let mut used = b.used.lock().unwrap_or_else(|e| e.into_inner());
        *used = used.saturating_sub(self.bytes);
        b.freed.notify_all();
    }
}

/// Reserves `bytes` of the budget for one frame, waiting while other frames hold too much of
/// it. `what` names the frame and the work in the error when `bytes` exceeds the whole budget.
pub fn reserve(bytes: u64, what: impl FnOnce() -> String) -> Result<Reservation> {
    let b = budget();
    if bytes > b.total {
        return Err(SchemaError::Pixels {
            problem: format!(
                "{} needs about {} of memory, more than the {} budget for frames in flight (--memory-budget)",
                what(),
                human(bytes),
                human(b.total)
            ),
        });
    }
    let mut used = b.used.lock().unwrap_or_else(|e| e.into_inner());
    while *used + bytes > b.total {
        used = b.freed.wait(used).unwrap_or_else(|e| e.into_inner());
    }
    *used += bytes;
    Ok(Reservation { bytes })
}

/// Bytes for people: `1.5 GiB`, `640 MiB`, `12 KiB`.
pub fn human(bytes: u64) -> String {
    const K: f64 = 1024.0;
    let b = bytes as f64;
    if b >= K * K * K {
        format!("{:.1} GiB", b / (K * K * K))
    } else if b >= K * K {
        format!("{:.0} MiB", b / (K * K))
    } else if b >= K {
        format!("{:.0} KiB", b / K)
    } else {
        format!("{bytes} bytes")
    }
}

/// Parses a size: bytes (`1048576`) or with a unit (`512M`, `512MiB`, `2G`, `2GiB`, `64K`);
/// units are powers of 1024.
pub fn parse_size(text: &str) -> std::result::Result<u64, String> {
    let t = text.trim();
    let split = t
        .find(|c: char| !c.is_ascii_digit() && c != '.')
        .unwrap_or(t.len());
    let (number, unit) = t.split_at(split);
    let scale: u64 = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1,
        "k" | "kb" | "kib" => 1 << 10,
        "m" | "mb" | "mib" => 1 << 20,
        "g" | "gb" | "gib" => 1 << 30,
        "t" | "tb" | "tib" => 1 << 40,
        _ => {
            return Err(format!(
                "`{text}` is not a size: give bytes or a number with K, M, G or T (e.g. 2G)"
            ));
        }
    };
    let value: f64 = number.parse().map_err(|_| {
        format!("`{text}` is not a size: give bytes or a number with K, M, G or T (e.g. 2G)")
    })?;
    let bytes = value * scale as f64;
    if !(bytes.is_finite() && bytes >= 1.0 && bytes < u64::MAX as f64) {
        return Err(format!("`{text}`: a budget must be at least one byte"));
    }
    Ok(bytes as u64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicU64, Ordering};

    #[test]
    fn sizes_parse() {
        assert_eq!(parse_size("512M").unwrap(), 512 << 20);
        assert_eq!(parse_size("2GiB").unwrap(), 2 << 30);
        assert_eq!(parse_size("1.5g").unwrap(), 3 << 29);
        assert_eq!(parse_size("4096").unwrap(), 4096);
        assert!(parse_size("lots").is_err());
        assert!(parse_size("0").is_err());
        assert_eq!(human(3 << 29), "1.5 GiB");
    }

    /// Many threads reserving at once never hold more than the budget together, and a share
    /// larger than the whole budget is refused at once instead of waiting for ever.
    #[test]
    fn reservations_never_exceed_the_budget_for_any_thread_count() {
        let total = total();
        let share = total / 3 + 1;
        let held = AtomicU64::new(0);
        let peak = AtomicU64::new(0);
        std::thread::scope(|s| {
            for _ in 0..8 {
                s.spawn(|| {
                    for _ in 0..20 {
                        let r = reserve(share, || "test frame".into()).unwrap();
                        let now = held.fetch_add(r.bytes(), Ordering::SeqCst) + r.bytes();
                        peak.fetch_max(now, Ordering::SeqCst);
                        std::thread::yield_now();
                        held.fetch_sub(r.bytes(), Ordering::SeqCst);
                    }
                });
            }
        });
        assert!(peak.load(Ordering::SeqCst) <= total);
        assert!(peak.load(Ordering::SeqCst) >= share);
        let e = reserve(total + 1, || "frame t/3 (x.jpg)".into()).unwrap_err();
        assert!(
            e.to_string().contains("frame t/3 (x.jpg) needs about")
                && e.to_string().contains("budget"),
            "{e}"
        );
    }
}
