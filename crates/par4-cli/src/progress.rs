//! Progress of long runs on stderr: an indicatif bar or spinner when stderr is a terminal and
//! `-q` was not given, nothing at all otherwise, so that a log file or a pipe never receives
//! control characters and scripts see only the messages of `tracing` and the errors.
//!
//! - [`Progress::spinner`] for one long computation without steps (an identification with
//!   `pairs = "all"` on a large campaign): used by `run/identify.rs`.
//! - [`Progress::counter`] for a known number of steps, such as the runs of a Monte Carlo
//!   simulation or validation (used by `run/study.rs`). `par4_sim` reports them through a
//!   callback `Option<&(dyn Fn(usize, usize) + Sync)>` called from worker threads with
//!   (done, total); [`Progress::set`] has that shape:
//!
//!   ```ignore
//!   let bar = progress::Progress::counter("simulating", config.runs);
//!   let summary = par4_sim::simulate(&config, Some(&|done, total| bar.set(done, total)))?;
//!   drop(bar); // clears the bar before the results are reported
//!   ```
//!
//! A bar is cleared when dropped (also on an early `?`), so an error message that follows
//! starts on a clean line. Messages printed while a bar is visible should go through
//! [`Progress::suspend`].

use std::borrow::Cow;
use std::io::IsTerminal as _;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

static QUIET: AtomicBool = AtomicBool::new(false);

const COUNTER_TEMPLATE: &str = "{msg} [{bar:40}] {pos}/{len} ({elapsed}, about {eta} left)";
const SPINNER_TEMPLATE: &str = "{spinner} {msg} ({elapsed})";

/// Records `-q`; called once by `main` before any command runs.
pub fn set_quiet(quiet: bool) {
    QUIET.store(quiet, Ordering::Relaxed);
}

/// Whether `-q` was given: only errors may be printed.
pub fn quiet() -> bool {
    QUIET.load(Ordering::Relaxed)
}

/// Progress is drawn only for a person watching a terminal who did not ask for silence.
fn visible(quiet: bool, stderr_is_terminal: bool) -> bool {
    !quiet && stderr_is_terminal
}

fn target() -> ProgressDrawTarget {
    if visible(quiet(), std::io::stderr().is_terminal()) {
        ProgressDrawTarget::stderr()
    } else {
        ProgressDrawTarget::hidden()
    }
}

fn style(template: &str) -> ProgressStyle {
    // The templates are constants of this file, checked by the tests; a bad one must still not
    // abort a run.
    ProgressStyle::with_template(template).unwrap_or_else(|_| ProgressStyle::default_bar())
}

/// A progress bar or spinner on stderr, hidden unless [`visible`]; cleared when dropped.
pub struct Progress {
    bar: ProgressBar,
    /// The most steps reported done: callbacks from worker threads can arrive out of order,
    /// and the bar must not move backwards.
    done: Mutex<u64>,
}

impl Progress {
    fn new(bar: ProgressBar) -> Self {
        Self {
            bar,
            done: Mutex::new(0),
        }
    }

    /// A bar for `total` steps, labelled `message`.
    pub fn counter(message: impl Into<Cow<'static, str>>, total: usize) -> Self {
        let bar = ProgressBar::with_draw_target(Some(total as u64), target());
        bar.set_style(style(COUNTER_TEMPLATE));
        bar.set_message(message);
        Self::new(bar)
    }

    /// A spinner with the elapsed time, for a computation whose steps are not reported.
    pub fn spinner(message: impl Into<Cow<'static, str>>) -> Self {
        let bar = ProgressBar::with_draw_target(None, target());
        bar.set_style(style(SPINNER_TEMPLATE));
        bar.set_message(message);
        if !bar.is_hidden() {
            // Ticks from a thread of indicatif: the computation does not report anything.
            bar.enable_steady_tick(Duration::from_millis(120));
        }
        Self::new(bar)
    }

    /// `done` of `total` steps; callable from several threads at once.
    pub fn set(&self, done: usize, total: usize) {
        // Under the lock, so that a thread reporting fewer steps cannot overwrite the position
        // set by one that reported more in between (an atomic max alone left that window).
        let mut most = self
            .done
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        *most = (*most).max(done as u64);
        self.bar.set_length(total as u64);
        self.bar.set_position(*most);
    }

    /// Changes the label.
    pub fn set_message(&self, message: impl Into<Cow<'static, str>>) {
        self.bar.set_message(message);
    }

    /// Runs `f` (which prints to stderr) with the bar hidden, then redraws it.
    #[allow(dead_code, reason = "no caller prints while a bar is shown yet")]
    pub fn suspend<R>(&self, f: impl FnOnce() -> R) -> R {
        self.bar.suspend(f)
    }

    /// Whether nothing is drawn.
    #[allow(dead_code, reason = "for the tests")]
    pub fn is_hidden(&self) -> bool {
        self.bar.is_hidden()
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.bar.finish_and_clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drawn_only_on_a_terminal_without_quiet() {
        assert!(visible(false, true));
        assert!(!visible(true, true));
        assert!(!visible(false, false));
        assert!(!visible(true, false));
    }

    #[test]
    fn the_templates_are_valid() {
        for template in [COUNTER_TEMPLATE, SPINNER_TEMPLATE] {
            assert!(ProgressStyle::with_template(template).is_ok(), "{template}");
        }
    }

    #[test]
    fn a_counter_follows_callbacks_from_threads_and_never_goes_back() {
        set_quiet(true);
        let bar = Progress::counter("runs", 10);
        assert!(bar.is_hidden());
        // The shape par4_sim calls from its worker threads, in any order.
        let callback: &(dyn Fn(usize, usize) + Sync) = &|done, total| bar.set(done, total);
        std::thread::scope(|s| {
            for done in [3, 1, 4, 2] {
                s.spawn(move || callback(done, 12));
            }
        });
        assert_eq!(bar.bar.length(), Some(12));
        assert_eq!(bar.bar.position(), 4);
        callback(2, 12);
        assert_eq!(bar.bar.position(), 4);
        assert!(Progress::spinner("identifying").is_hidden());
        set_quiet(false);
    }
}
