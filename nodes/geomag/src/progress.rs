//! Progress bars for the long jobs (replay, run, demo, export) and the nodes' periodic status
//! line. Bars are drawn only when stderr is a terminal; otherwise they are hidden, so logs and
//! CI output stay clean.

use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::time::Duration;

/// A bar of `len` steps counting `unit`, labelled `what`; hidden unless stderr is a terminal.
pub fn bar(len: u64, what: &str, unit: &str) -> ProgressBar {
    if !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len);
    let template = format!(
        "{{prefix:>8}} [{{elapsed_precise}}] [{{wide_bar}}] {{human_pos}}/{{human_len}} {unit} {{msg}} (eta {{eta}})"
    );
    if let Ok(style) = ProgressStyle::with_template(&template) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_prefix(what.to_string());
    bar
}

/// An interval ticking every `every` from one period from now (never when `None`).
pub fn status_ticker(every: Option<Duration>) -> tokio::time::Interval {
    // Without a period the ticker is never polled (the select branch is disabled); a long
    // period keeps it valid.
    let period = every.unwrap_or(Duration::from_secs(86_400));
    let mut ticker = tokio::time::interval_at(tokio::time::Instant::now() + period, period);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    ticker
}
