//! Diagnostics on stderr through `tracing`; stdout carries only results.

use std::io::IsTerminal as _;

use tracing::level_filters::LevelFilter;

/// The level selected by the global flags: warn by default, `-v` info, `-vv` debug, `-vvv`
/// trace, `-q` errors only.
pub fn level(quiet: bool, verbose: u8) -> LevelFilter {
    match (quiet, verbose) {
        (true, _) => LevelFilter::ERROR,
        (false, 0) => LevelFilter::WARN,
        (false, 1) => LevelFilter::INFO,
        (false, 2) => LevelFilter::DEBUG,
        (false, _) => LevelFilter::TRACE,
    }
}

/// Installs the stderr subscriber.
pub fn init(level: LevelFilter) {
    // `try_init`: a second initialisation (possible in tests) keeps the first subscriber.
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_max_level(level)
        .with_target(false)
        // Colour codes only for a person at a terminal, never into a log file.
        .with_ansi(std::io::stderr().is_terminal() && std::env::var_os("NO_COLOR").is_none())
        .without_time()
        .try_init();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_map_to_levels() {
        assert_eq!(level(false, 0), LevelFilter::WARN);
        assert_eq!(level(false, 1), LevelFilter::INFO);
        assert_eq!(level(false, 2), LevelFilter::DEBUG);
        assert_eq!(level(false, 5), LevelFilter::TRACE);
        assert_eq!(level(true, 0), LevelFilter::ERROR);
    }
}
