//! Input mutation for the fuzz tests of the readers (shared by `par4-model`, `par4-identify` and
//! `par4-cli` through `#[path]`, so that the three crates fuzz in the same way).
//!
//! A valid file reaches the deep paths of a reader (every column found, rows parsed, averaging,
//! lookups by id) where random bytes stop at the first line. Small edits of valid files are
//! therefore the main source of cases, as in AFL-style mutation fuzzing: bit flips, byte
//! replacement, deletions, insertions of tokens that readers treat specially, line duplication,
//! deletion and swaps, truncation. Positions are fractions of the length at the time the edit is
//! applied (a `u64` read as a binary fraction), so any sequence applies to any file and shrinks
//! towards the start of the file.

#![allow(dead_code, reason = "each fuzz test file uses a different subset")]

use std::fmt;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicUsize, Ordering};

use proptest::prelude::*;
use proptest::test_runner::{TestCaseError, TestRunner};

/// Tokens that the readers of par4 give a meaning to, or that are classic edge cases of number
/// and text parsing.
pub const TOKENS: &[&str] = &[
    ",",
    ";",
    "\t",
    " ",
    "   ",
    "\"",
    "\"\"",
    "\n",
    "\r\n",
    "\r",
    "#",
    "//",
    "=",
    "[",
    "]",
    "{",
    "}",
    "'",
    "''",
    "'''",
    "\"\"\"",
    "[[chain]]",
    ".",
    ",5",
    "-",
    "+",
    "e",
    "E",
    "0",
    "9",
    "-0",
    "00",
    "1e308",
    "e308",
    "-1e308",
    "e-320",
    "1e999",
    "NaN",
    "nan",
    "inf",
    "-inf",
    "Infinity",
    "0x10",
    "1_000",
    "true",
    "1979-05-27",
    "18446744073709551616",
    "-1",
    "x",
    "q0",
    "id",
    "name",
    "a",
    "b",
    "P001",
    "Collection Group Target X Y Z",
    "\u{feff}",
    "\u{0}",
    "é",
    "\u{2028}",
    "\u{fffd}",
    "\\",
    "\\u00e9",
    "h",
    "arm",
    "forearm",
    "forarm",
    "kind",
    "identify",
];

/// A position as a fraction of a length: `p / 2^64`.
pub type Pos = u64;

/// The index that `pos` stands for in a sequence of `len` items (`len > 0`).
pub fn at(pos: Pos, len: usize) -> usize {
    ((len as u128 * u128::from(pos)) >> 64) as usize
}

/// Values that replace a whole cell: extremes of `f64` (finite values whose square or product
/// with a unit factor overflows, subnormals), non-finite spellings, empty and text cells.
pub const CELLS: &[&str] = &[
    "1e307",
    "-1.7e308",
    "1.7976931348623157e308",
    "1e200",
    "-1e160",
    "1e155",
    "1e-320",
    "5e-324",
    "1e999",
    "NaN",
    "inf",
    "-inf",
    "",
    "0",
    "-0",
    "1e15",
    "0.5",
    "0,5",
    "-0,5e300",
    "123456789012345678901234567890",
    "\"\"",
    "\"1,5\"",
    "P001",
    "x",
    "q0",
];

/// One edit of a byte string.
#[derive(Debug, Clone)]
pub enum Mutation {
    /// XOR one byte with `1 << bit`.
    Flip(Pos, u8),
    /// Replace one byte.
    Set(Pos, u8),
    /// Remove up to this many bytes.
    Delete(Pos, u8),
    /// Insert bytes (a token or random bytes).
    Insert(Pos, Vec<u8>),
    /// Replace the cell (the run of bytes between delimiters) around a position.
    ReplaceCell(Pos, &'static str),
    /// Repeat a line right after itself.
    DuplicateLine(Pos),
    /// Remove a line.
    DeleteLine(Pos),
    /// Exchange two lines.
    SwapLines(Pos, Pos),
    /// Keep only the first bytes.
    Truncate(Pos),
}

/// A mutated (or random) input, printed as text when proptest reports it.
#[derive(Clone)]
pub struct Input(pub Vec<u8>);

impl Input {
    /// The input as the `&str` readers take: invalid UTF-8 becomes U+FFFD, as a tool that
    /// decodes leniently before calling the parser would produce.
    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.0).into_owned()
    }
}

impl fmt::Debug for Input {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Input({:?})", String::from_utf8_lossy(&self.0))
    }
}

fn insertion() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        3 => proptest::sample::select(TOKENS).prop_map(|t| t.as_bytes().to_vec()),
        1 => proptest::collection::vec(any::<u8>(), 1..6),
    ]
}

/// One random edit.
pub fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        2 => (any::<Pos>(), 0u8..8).prop_map(|(i, b)| Mutation::Flip(i, b)),
        1 => (any::<Pos>(), any::<u8>()).prop_map(|(i, b)| Mutation::Set(i, b)),
        2 => (any::<Pos>(), 1u8..12).prop_map(|(i, n)| Mutation::Delete(i, n)),
        4 => (any::<Pos>(), insertion()).prop_map(|(i, t)| Mutation::Insert(i, t)),
        2 => (any::<Pos>(), proptest::sample::select(CELLS))
            .prop_map(|(i, c)| Mutation::ReplaceCell(i, c)),
        2 => any::<Pos>().prop_map(Mutation::DuplicateLine),
        1 => any::<Pos>().prop_map(Mutation::DeleteLine),
        1 => (any::<Pos>(), any::<Pos>()).prop_map(|(a, b)| Mutation::SwapLines(a, b)),
        1 => any::<Pos>().prop_map(Mutation::Truncate),
    ]
}

/// The byte ranges of the lines of `bytes`, each with its `\n`.
fn lines(bytes: &[u8]) -> Vec<std::ops::Range<usize>> {
    let mut out = Vec::new();
    let mut start = 0;
    for (i, &b) in bytes.iter().enumerate() {
        if b == b'\n' {
            out.push(start..i + 1);
            start = i + 1;
        }
    }
    if start < bytes.len() {
        out.push(start..bytes.len());
    }
    out
}

/// Applies the edits in order.
pub fn apply(base: &[u8], edits: &[Mutation]) -> Vec<u8> {
    let mut bytes = base.to_vec();
    for edit in edits {
        let len = bytes.len();
        match edit {
            Mutation::Flip(i, bit) if len > 0 => bytes[at(*i, len)] ^= 1 << bit,
            Mutation::Set(i, b) if len > 0 => bytes[at(*i, len)] = *b,
            Mutation::Delete(i, n) if len > 0 => {
                let start = at(*i, len);
                let end = (start + usize::from(*n)).min(len);
                bytes.drain(start..end);
            }
            Mutation::Insert(i, token) => {
                let start = at(*i, len + 1);
                bytes.splice(start..start, token.iter().copied());
            }
            Mutation::ReplaceCell(i, cell) if len > 0 => {
                let delimiter = |b: &u8| b",;\t \n\r=".contains(b);
                let mid = at(*i, len);
                let start = bytes[..mid]
                    .iter()
                    .rposition(delimiter)
                    .map_or(0, |k| k + 1);
                let end = bytes[mid..]
                    .iter()
                    .position(delimiter)
                    .map_or(len, |k| mid + k);
                bytes.splice(start..end, cell.bytes());
            }
            Mutation::DuplicateLine(i) => {
                let lines = lines(&bytes);
                if !lines.is_empty() {
                    let line = lines[at(*i, lines.len())].clone();
                    let mut copy = bytes[line.clone()].to_vec();
                    if copy.last() != Some(&b'\n') {
                        copy.insert(0, b'\n');
                    }
                    bytes.splice(line.end..line.end, copy);
                }
            }
            Mutation::DeleteLine(i) => {
                let lines = lines(&bytes);
                if !lines.is_empty() {
                    bytes.drain(lines[at(*i, lines.len())].clone());
                }
            }
            Mutation::SwapLines(a, b) => {
                let lines = lines(&bytes);
                let (a, b) = (at(*a, lines.len().max(1)), at(*b, lines.len().max(1)));
                if a != b {
                    let (first, second) = (lines[a.min(b)].clone(), lines[a.max(b)].clone());
                    let mut out = bytes[..first.start].to_vec();
                    out.extend_from_slice(&bytes[second.clone()]);
                    out.extend_from_slice(&bytes[first.end..second.start]);
                    out.extend_from_slice(&bytes[first.clone()]);
                    out.extend_from_slice(&bytes[second.end..]);
                    bytes = out;
                }
            }
            Mutation::Truncate(i) => {
                let keep = at(*i, len + 1);
                bytes.truncate(keep);
            }
            // An edit of a byte in an empty input has nothing to act on.
            Mutation::Flip(..)
            | Mutation::Set(..)
            | Mutation::Delete(..)
            | Mutation::ReplaceCell(..) => {}
        }
    }
    bytes
}

/// `base` after 1 to 8 random edits.
pub fn mutated(base: Vec<u8>) -> impl Strategy<Value = Input> {
    proptest::collection::vec(mutation(), 1..=8).prop_map(move |edits| Input(apply(&base, &edits)))
}

/// One of `bases` after 1 to 8 random edits, with the index of the base.
pub fn mutated_one_of(bases: Vec<Vec<u8>>) -> impl Strategy<Value = (usize, Input)> {
    let n = bases.len();
    (0..n, proptest::collection::vec(mutation(), 1..=8))
        .prop_map(move |(k, edits)| (k, Input(apply(&bases[k], &edits))))
}

/// Random bytes, biased towards the characters that delimit and build numbers so that some
/// cases get past the first line.
pub fn random_input() -> impl Strategy<Value = Input> {
    const ALPHABET: &[u8] = b"0123456789.,;\t \n\r-+eE#/\"'=[]{}xyzqabhid";
    prop_oneof![
        proptest::collection::vec(any::<u8>(), 0..300),
        proptest::collection::vec(proptest::sample::select(ALPHABET), 0..300),
    ]
    .prop_map(Input)
}

/// A proptest config with `cases` cases.
///
/// No failure file: proptest looks for it relative to the working directory, which under
/// `cargo test` is the crate and not the workspace that `file!()` is relative to, so it would
/// only print a warning. A failure prints the shrunk input as text (see [`Input`]), which is
/// what a regression test needs.
pub fn config(cases: u32) -> ProptestConfig {
    ProptestConfig {
        cases,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// What a reader did with an input that did not make it panic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// The input was accepted (and the result passed the test's checks).
    Accepted,
    /// The input was refused with a message that passed the test's checks.
    Rejected,
}

/// How many cases of a [`fuzz`] run were accepted and rejected.
#[derive(Debug, Clone, Copy)]
pub struct Tally {
    /// Accepted inputs.
    pub accepted: usize,
    /// Rejected inputs.
    pub rejected: usize,
}

impl Tally {
    /// Fails unless both outcomes occurred: a run in which every case is refused at the same
    /// early check, or every case is accepted, has not fuzzed the reader's error paths or its
    /// accepting path, whatever its case count says.
    pub fn assert_both(&self, what: &str) {
        assert!(
            self.accepted > 0 && self.rejected > 0,
            "{what}: {} accepted and {} rejected: the inputs do not exercise both paths",
            self.accepted,
            self.rejected
        );
    }
}

/// Runs `check` on `cases` inputs from `strategy`; panics with the shrunk failing input if a
/// check fails or panics.
pub fn fuzz<S: Strategy>(
    cases: u32,
    strategy: S,
    check: impl Fn(&S::Value) -> Result<Verdict, TestCaseError>,
) -> Tally {
    let accepted = AtomicUsize::new(0);
    let rejected = AtomicUsize::new(0);
    let mut runner = TestRunner::new(config(cases));
    let result = runner.run(&strategy, |value| {
        let verdict = check(&value)?;
        let counter = match verdict {
            Verdict::Accepted => &accepted,
            Verdict::Rejected => &rejected,
        };
        counter.fetch_add(1, Ordering::Relaxed);
        Ok(())
    });
    if let Err(e) = result {
        panic!("{e}");
    }
    Tally {
        accepted: accepted.into_inner(),
        rejected: rejected.into_inner(),
    }
}

/// Calls `f`, turning a panic into a test failure that names `what` and shows `input`.
pub fn no_panic<T>(
    what: &str,
    input: &dyn fmt::Debug,
    f: impl FnOnce() -> T,
) -> Result<T, TestCaseError> {
    catch_unwind(AssertUnwindSafe(f)).map_err(|payload| {
        let message = payload
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| payload.downcast_ref::<&str>().copied())
            .unwrap_or("(no message)");
        TestCaseError::fail(format!("{what} panicked ({message}) on {input:?}"))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The position that stands for index `i` of `n`: the middle of its slice of `2^64`.
    fn pos(i: usize, n: usize) -> Pos {
        let p = ((2 * i as u128 + 1) << 64) / (2 * n as u128);
        let p = p as Pos;
        assert_eq!(at(p, n), i);
        p
    }

    #[test]
    fn edits_do_what_they_say() {
        let base = b"a,b\n1,2\n3,4\n";
        let edit = |m: Mutation| apply(base, &[m]);
        assert_eq!(
            edit(Mutation::DuplicateLine(pos(1, 3))),
            b"a,b\n1,2\n1,2\n3,4\n"
        );
        assert_eq!(edit(Mutation::DeleteLine(pos(0, 3))), b"1,2\n3,4\n");
        assert_eq!(
            edit(Mutation::SwapLines(pos(2, 3), pos(0, 3))),
            b"3,4\n1,2\na,b\n"
        );
        assert_eq!(edit(Mutation::Truncate(pos(5, 13))), b"a,b\n1");
        assert_eq!(
            edit(Mutation::Insert(pos(0, 13), b"x".to_vec())),
            b"xa,b\n1,2\n3,4\n"
        );
        assert_eq!(edit(Mutation::Delete(pos(0, 12), 4)), b"1,2\n3,4\n");
        assert_eq!(edit(Mutation::Flip(pos(0, 12), 0)), b"`,b\n1,2\n3,4\n");
        assert_eq!(apply(b"", &[Mutation::Flip(0, 3)]), b"");
        assert_eq!(
            edit(Mutation::ReplaceCell(pos(6, 12), "1e307")),
            b"a,b\n1,1e307\n3,4\n"
        );
        // At a delimiter, the cell that it ends is replaced.
        assert_eq!(
            edit(Mutation::ReplaceCell(pos(3, 12), "x")),
            b"a,x\n1,2\n3,4\n"
        );
        // A last line without `\n` is duplicated onto a line of its own.
        assert_eq!(
            apply(b"a\nb", &[Mutation::DuplicateLine(pos(1, 2))]),
            b"a\nb\nb"
        );
    }
}
