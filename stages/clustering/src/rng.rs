//! A small seeded PRNG (SplitMix64) so that training depends on nothing but its inputs and seed.

/// SplitMix64 (Steele, Lea & Flood 2014): tiny, fast, and good enough to seed k-means.
pub(crate) struct SplitMix64(u64);

impl SplitMix64 {
    pub(crate) fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }

    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub(crate) fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in `0..n` (`n > 0`), by the multiply-shift map (bias below 2^-32 for the sizes here).
    pub(crate) fn below(&mut self, n: usize) -> usize {
        ((u128::from(self.next_u64()) * n as u128) >> 64) as usize
    }
}

/// The seed of one k-means run: derived from the user's seed, the channel and the run's place
/// (tree node index or residual level), so runs do not depend on the order they are scheduled in.
pub(crate) fn derive_seed(seed: u64, channel: &str, place: u64) -> u64 {
    // FNV-1a of the channel name.
    let mut h: u64 = 0xCBF2_9CE4_8422_2325;
    for b in channel.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01B3);
    }
    let mut r =
        SplitMix64::new(seed ^ h.rotate_left(17) ^ place.wrapping_mul(0xD6E8_FEB8_6659_FD93));
    r.next_u64()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn below_stays_in_range_and_seeds_differ() {
        let mut r = SplitMix64::new(7);
        for n in 1..50 {
            assert!(r.below(n) < n);
        }
        let u = r.next_f64();
        assert!((0.0..1.0).contains(&u));
        assert_ne!(derive_seed(1, "edge", 0), derive_seed(1, "colour", 0));
        assert_ne!(derive_seed(1, "edge", 0), derive_seed(1, "edge", 1));
        assert_ne!(derive_seed(1, "edge", 0), derive_seed(2, "edge", 0));
    }
}
