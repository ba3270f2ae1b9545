//! `report.html` renders in a real browser (issue 5): headless Chromium takes a screenshot of
//! the report of an identification and dumps the DOM it built.
//!
//! The browser is looked up on `PATH` as `chromium` or `chromium-browser`. A machine with only
//! Rust has neither: the test then prints a line starting `SKIPPED:` that names them, and
//! passes. With `PAR4_REQUIRE_BROWSER=1` (set by `.ci/run`, which installs Debian's
//! `chromium`) a missing browser fails the test instead.

use std::collections::HashSet;
use std::io::{Read as _, Write as _};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::{fixtures, par4_in};

/// The viewport: the report's width, and tall enough for the whole identify report of 22
/// parameters (about 4000 px), down to the correlation matrix.
const WINDOW: (u32, u32) = (1200, 4800);

/// Chromium normally takes a second or two; a hung browser must not hang the test suite.
const TIMEOUT: Duration = Duration::from_secs(120);

/// The names the browser goes by: Debian's package installs `chromium`, others
/// `chromium-browser`.
const BROWSERS: [&str; 2] = ["chromium", "chromium-browser"];

/// The first of [`BROWSERS`] on `PATH` that is an executable file, as a shell would find it.
fn find_chromium() -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .flat_map(|dir| BROWSERS.map(|name| dir.join(name)))
        .find(|candidate| is_executable(candidate))
}

fn is_executable(path: &Path) -> bool {
    use std::os::unix::fs::PermissionsExt as _;
    // `metadata` follows symlinks, as `/usr/bin/chromium` may be one.
    std::fs::metadata(path).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
}

/// Whether a missing browser must fail the test (`PAR4_REQUIRE_BROWSER=1`) rather than skip it.
fn browser_required() -> bool {
    std::env::var_os("PAR4_REQUIRE_BROWSER").is_some_and(|v| v == "1")
}

struct Output {
    stdout: String,
    stderr: String,
}

/// Runs Chromium headless on `page` with a fresh profile and the extra `args`.
fn chromium(browser: &Path, profile: &Path, page: &Path, args: &[String]) -> Output {
    let mut child = Command::new(browser)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            // Console messages and uncaught exceptions of the page go to stderr.
            "--enable-logging=stderr",
            "--v=0",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(format!("--window-size={},{}", WINDOW.0, WINDOW.1))
        .args(args)
        .arg(format!("file://{}", page.display()))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("chromium starts");
    // Read both pipes while waiting, so that a chatty browser cannot block on a full pipe.
    let mut out = child.stdout.take().unwrap();
    let mut err = child.stderr.take().unwrap();
    let stdout = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = out.read_to_string(&mut s);
        s
    });
    let stderr = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = err.read_to_string(&mut s);
        s
    });
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if start.elapsed() > TIMEOUT {
            let _ = child.kill();
            let _ = child.wait();
            panic!("chromium did not finish within {TIMEOUT:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let output = Output {
        stdout: stdout.join().unwrap(),
        stderr: stderr.join().unwrap(),
    };
    assert!(status.success(), "chromium: {status}\n{}", output.stderr);
    output
}

/// What the page reported to its console; it has no script, so there must be nothing.
fn console_messages(stderr: &str) -> Vec<&str> {
    stderr
        .lines()
        .filter(|l| l.contains(":CONSOLE") || l.contains("Uncaught"))
        .collect()
}

struct Pixels {
    width: u32,
    height: u32,
    rgb: Vec<[u8; 3]>,
}

fn decode_png(path: &Path) -> Pixels {
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let decoder = png::Decoder::new_with_limits(file, png::Limits { bytes: 512 << 20 });
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.bit_depth, png::BitDepth::Eight);
    let channels = match info.color_type {
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        other => panic!("unexpected colour type {other:?}"),
    };
    let rgb = buf[..info.buffer_size()]
        .chunks_exact(channels)
        .map(|p| [p[0], p[1], p[2]])
        .collect();
    Pixels {
        width: info.width,
        height: info.height,
        rgb,
    }
}

/// Pixels clearly of one hue: that channel at least 100 above both others. Text and table
/// borders are grey and never count.
fn count_hue(pixels: &Pixels, channel: usize) -> usize {
    pixels
        .rgb
        .iter()
        .filter(|p| {
            let others = (0..3)
                .filter(|&c| c != channel)
                .map(|c| p[c])
                .max()
                .unwrap();
            i32::from(p[channel]) - i32::from(others) >= 100
        })
        .count()
}

#[test]
fn the_identification_report_renders_in_chromium_with_its_figures() {
    let Some(browser) = find_chromium() else {
        let missing = format!(
            "neither `{}` nor `{}` is an executable on PATH",
            BROWSERS[0], BROWSERS[1]
        );
        assert!(
            !browser_required(),
            "PAR4_REQUIRE_BROWSER=1, but {missing}: this test renders report.html in Chromium; \
             install it (Debian: `apt-get install chromium`, as .ci/run does)"
        );
        // Not `eprintln!`: the test harness captures that and shows it only for a failing test
        // or with `--nocapture`, and a skip must be seen.
        let _ = writeln!(
            std::io::stderr().lock(),
            "SKIPPED: {}: {missing}, so report.html was not rendered in a browser; install \
             Chromium to run it, and set PAR4_REQUIRE_BROWSER=1 to make its absence an error",
            module_path!()
        );
        return;
    };
    let scratch = tempfile::tempdir().unwrap();
    let out = scratch.path().join("out");
    let job = fixtures("jobs").join("identify_campaign_a.toml");
    let run = par4_in(
        scratch.path(),
        &[
            "run",
            job.to_str().unwrap(),
            "--output",
            out.to_str().unwrap(),
        ],
    );
    assert_eq!(run.code, Some(0), "{}", run.stderr);
    let page = out.join("report.html");
    let html = std::fs::read_to_string(&page).unwrap();

    // The DOM as Chromium parsed it.
    let dom = chromium(
        &browser,
        &scratch.path().join("profile-dom"),
        &page,
        &["--dump-dom".to_owned()],
    );
    let messages = console_messages(&dom.stderr);
    assert!(messages.is_empty(), "console output: {messages:#?}");
    let dom = dom.stdout;
    assert!(dom.trim_end().ends_with("</html>"), "truncated DOM");
    for heading in [
        "<h1>par4 identification report</h1>",
        "<h2>Data</h2>",
        "<h2>Solver</h2>",
        "<h2>Distance errors</h2>",
        "<h2>Estimates</h2>",
        "<h2>Identifiability and correlations</h2>",
    ] {
        assert!(dom.contains(heading), "{heading} missing from the DOM");
    }
    let figures = html.matches("<figure>").count();
    assert_eq!(
        figures, 6,
        "distance errors, histogram, spectrum, correlations, accuracy map, shot statistics"
    );
    assert_eq!(
        dom.matches("<figure><svg").count(),
        figures,
        "every figure holds an SVG in the DOM"
    );
    assert!(
        !dom.contains("figure unavailable"),
        "a figure failed to draw"
    );
    // Self-contained: nothing to fetch, nothing to run.
    for external in ["<script", "<link", "<img", " src=", "<iframe"] {
        assert!(!dom.contains(external), "the report uses {external}");
    }

    // What it looks like.
    let png = scratch.path().join("report.png");
    let shot = chromium(
        &browser,
        &scratch.path().join("profile-shot"),
        &page,
        &[format!("--screenshot={}", png.display())],
    );
    let messages = console_messages(&shot.stderr);
    assert!(messages.is_empty(), "console output: {messages:#?}");
    let pixels = decode_png(&png);
    assert_eq!((pixels.width, pixels.height), WINDOW);
    let total = pixels.rgb.len();
    let non_white = pixels
        .rgb
        .iter()
        .filter(|p| p.iter().any(|&c| c < 235))
        .count();
    let distinct: HashSet<[u8; 3]> = pixels.rgb.iter().copied().collect();
    let (red, blue) = (count_hue(&pixels, 0), count_hue(&pixels, 2));
    // One marker of the distance figure covers about 25 px, and each series has 60 (one per
    // pair): 20 markers' worth of each hue means the figures were drawn, not just their
    // captions. The histogram bars and the correlation cells add more of both.
    let twenty_markers = 20 * 25;
    let summary = format!(
        "{non_white} of {total} pixels not white, {} colours, {red} red, {blue} blue",
        distinct.len()
    );
    assert!(red >= twenty_markers, "too little red: {summary}");
    assert!(blue >= twenty_markers, "too little blue: {summary}");
    // The report renders about 9% of its pixels non-white; the same page with its figures
    // removed, about 2%, and a blank page none: 5% needs the figures.
    assert!(non_white * 20 >= total, "mostly blank: {summary}");
    // Only against a blank or single-colour page: antialiased text alone has hundreds.
    assert!(distinct.len() >= 64, "too few colours: {summary}");
}
