//! Uniform local binary patterns LBP(8,1) (Ojala, Pietikäinen and Mäenpää, 2002).
//!
//! Bit `p` of a code is set when the neighbour at angle `p` × 45° is at least as bright as the
//! centre. Angles are measured as the gradient orientations are, in image coordinates (x to the
//! right, y down): bit 0 is the east neighbour, bit 1 south-east, bit 2 south, bit 3
//! south-west, bit 4 west, bit 5 north-west, bit 6 north, bit 7 north-east. The neighbours are
//! the 3 × 3 square ones (the original LBP), not interpolated points on a circle: on 8-bit
//! images the interpolation mostly adds rounding noise to the diagonal bits.
//!
//! A pattern is uniform when its circular bit string has at most two 0/1 transitions; there
//! are 58 of them. They get bins 0..=57 in increasing code order (code 0 → bin 0, code 255 →
//! bin 57) and every other code goes to bin 58.

use crate::params::TEXTURE_BINS;

/// The bin of every non-uniform code.
pub const NON_UNIFORM_BIN: usize = TEXTURE_BINS - 1;

/// The bin of the all-ones code: a flat patch (every neighbour equal to the centre).
pub const FLAT_BIN: usize = TEXTURE_BINS - 2;

const fn transitions(code: u8) -> u32 {
    (code ^ code.rotate_right(1)).count_ones()
}

const fn table() -> [u8; 256] {
    let mut t = [0u8; 256];
    let mut next = 0u8;
    let mut code = 0usize;
    while code < 256 {
        if transitions(code as u8) <= 2 {
            t[code] = next;
            next += 1;
        } else {
            t[code] = NON_UNIFORM_BIN as u8;
        }
        code += 1;
    }
    t
}

/// Texture bin of every LBP code.
pub static BIN_OF_CODE: [u8; 256] = table();

/// Texture bin of an LBP code.
pub fn bin(code: u8) -> usize {
    usize::from(BIN_OF_CODE[usize::from(code)])
}

/// The LBP(8,1) code of a centre and its neighbours in bit order (E, SE, S, SW, W, NW, N, NE).
#[inline]
pub fn code(centre: u8, neighbours: [u8; 8]) -> u8 {
    let mut c = 0u8;
    for (p, &n) in neighbours.iter().enumerate() {
        c |= u8::from(n >= centre) << p;
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exactly_58_uniform_codes_get_distinct_bins() {
        let mut seen = [0u32; TEXTURE_BINS];
        for c in 0..=255u8 {
            seen[bin(c)] += 1;
        }
        assert!(seen[..NON_UNIFORM_BIN].iter().all(|&n| n == 1));
        assert_eq!(seen[NON_UNIFORM_BIN], 256 - 58);
        assert_eq!(bin(0), 0);
        assert_eq!(bin(255), FLAT_BIN);
        // 0b0101_0101 alternates: eight transitions.
        assert_eq!(bin(0x55), NON_UNIFORM_BIN);
        // Five consecutive ones: uniform.
        assert_ne!(bin(0b1111_1000), NON_UNIFORM_BIN);
        // Uniformity does not depend on rotation.
        for c in 0..=255u8 {
            for k in 0..8 {
                assert_eq!(
                    bin(c) == NON_UNIFORM_BIN,
                    bin(c.rotate_left(k)) == NON_UNIFORM_BIN
                );
            }
        }
    }

    #[test]
    fn code_sets_bits_for_neighbours_at_least_as_bright() {
        assert_eq!(code(10, [10; 8]), 255);
        assert_eq!(code(10, [9; 8]), 0);
        assert_eq!(code(10, [11, 0, 0, 0, 0, 0, 0, 12]), 0b1000_0001);
    }
}
