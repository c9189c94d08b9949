//! Training progress, reported to a callback the pipeline turns into a progress bar.

use std::sync::atomic::{AtomicU64, Ordering};

/// How far the training of one channel is. The unit is a *descriptor-level*: every descriptor
/// is clustered once per level, so `total` = descriptors × depth, and a tree node that stays a
/// leaf counts its descriptors for all the levels below it at once.
///
/// Reports come after every trained tree node (or residual level), from whichever thread
/// trained it, so two reports may arrive out of order: keep the largest `done`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Progress<'a> {
    pub channel: &'a str,
    /// The level being trained, 1..=depth (0 in the report at the start).
    pub level: u32,
    pub done: u64,
    pub total: u64,
}

/// A progress callback that ignores every report.
pub fn no_progress(_: Progress<'_>) {}

pub(crate) struct Reporter<'a> {
    channel: &'a str,
    total: u64,
    done: AtomicU64,
    callback: &'a (dyn Fn(Progress<'_>) + Sync),
}

impl<'a> Reporter<'a> {
    pub(crate) fn new(
        channel: &'a str,
        total: u64,
        callback: &'a (dyn Fn(Progress<'_>) + Sync),
    ) -> Self {
        callback(Progress {
            channel,
            level: 0,
            done: 0,
            total,
        });
        Reporter {
            channel,
            total,
            done: AtomicU64::new(0),
            callback,
        }
    }

    pub(crate) fn add(&self, level: u32, units: u64) {
        let done = self.done.fetch_add(units, Ordering::Relaxed) + units;
        (self.callback)(Progress {
            channel: self.channel,
            level,
            done,
            total: self.total,
        });
    }
}
