//! What the unit tests of several modules share.

/// Marsaglia's xorshift64 from `seed` (not zero): a deterministic stream of bits for tests.
pub(crate) fn xorshift(seed: u64) -> impl FnMut() -> u64 {
    let mut state = seed;
    move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    }
}
