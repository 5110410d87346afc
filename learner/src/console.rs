//! Progress on the terminal that started the run.
//!
//! `launch` gives the learner its own stdout (the terminal) and sends its stderr to
//! `logs/learner.log`. indicatif draws on stderr by default, where a bar can only end up in the
//! log file (hidden there, as that is not a terminal), so the bars here draw on stdout: visible
//! under `launch` and when the learner runs alone, hidden where stdout is a pipe or a file (CI,
//! tests), which keeps those outputs free of control codes. Iterations long enough to print a
//! line each (RL) carry their rate and ETA in the line instead ([`Eta`]).

use std::time::Instant;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// A bar of `len` units on stdout with an indicatif `template` (`{per_sec}`, `{eta}`, ...).
pub fn bar(len: u64, template: &str) -> ProgressBar {
    let pb = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stdout());
    pb.set_style(ProgressStyle::with_template(template).expect("a valid progress template"));
    pb
}

/// Rate and remaining time of a loop over `total` units, measured from the units done when
/// this process started it (a resumed run does not count the interrupted attempt's).
#[derive(Clone, Debug)]
pub struct Eta {
    t0: Instant,
    first: u64,
    total: u64,
}

impl Eta {
    /// Starts measuring with `done` of `total` units already done.
    pub fn new(done: u64, total: u64) -> Self {
        Self {
            t0: Instant::now(),
            first: done,
            total,
        }
    }

    /// `"7/30, 12.3 s/it, ETA 4m43s"` once `done` units are done.
    pub fn line(&self, done: u64) -> String {
        let per = self.t0.elapsed().as_secs_f64() / done.saturating_sub(self.first).max(1) as f64;
        let left = self.total.saturating_sub(done) as f64 * per;
        format!("{done}/{}, {per:.1} s/it, ETA {}", self.total, clock(left))
    }
}

/// Seconds as `1h02m`, `4m43s` or `9s`.
fn clock(s: f64) -> String {
    let s = s.max(0.0).round() as u64;
    match (s / 3600, s / 60 % 60, s % 60) {
        (0, 0, sec) => format!("{sec}s"),
        (0, m, sec) => format!("{m}m{sec:02}s"),
        (h, m, _) => format!("{h}h{m:02}m"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clock_reads_like_a_clock() {
        assert_eq!(clock(9.4), "9s");
        assert_eq!(clock(283.0), "4m43s");
        assert_eq!(clock(3720.0), "1h02m");
        assert_eq!(clock(-3.0), "0s");
    }

    #[test]
    fn eta_counts_from_where_this_process_started() {
        let e = Eta::new(10, 30);
        let line = e.line(10);
        assert!(line.starts_with("10/30, "), "{line}");
        assert!(e.line(30).ends_with("ETA 0s"), "{}", e.line(30));
    }
}
