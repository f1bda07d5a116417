//! The simulator's own pseudo-random generator.
//!
//! Written out here rather than taken from a crate so that a seed produces the same session
//! bit for bit whatever crate versions are resolved: xoshiro256** (Blackman and Vigna) seeded
//! through SplitMix64, and Gaussian deviates by Marsaglia's polar method.

/// SplitMix64: expands one `u64` seed into the well-mixed state words xoshiro needs (its authors'
/// recommended seeding; a raw small seed would leave the xoshiro state mostly zero bits).
#[derive(Clone, Debug)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
}

/// xoshiro256**, with a cached second deviate for the polar method.
#[derive(Clone, Debug)]
pub struct Xoshiro256StarStar {
    s: [u64; 4],
    spare_gaussian: Option<f64>,
}

impl Xoshiro256StarStar {
    pub fn seed_from_u64(seed: u64) -> Self {
        let mut mix = SplitMix64::new(seed);
        let s = [
            mix.next_u64(),
            mix.next_u64(),
            mix.next_u64(),
            mix.next_u64(),
        ];
        // SplitMix64 is a bijection of its counter, so four consecutive outputs are never all
        // zero: the one state xoshiro cannot leave is unreachable from any seed.
        Self {
            s,
            spare_gaussian: None,
        }
    }

    /// A generator for substream `stream` of a user seed: the device parameters, the gyro noise
    /// and the temperature noise drawn for one seed come from unrelated streams, so changing
    /// how many numbers one of them draws leaves the others as they were.
    pub fn for_stream(seed: u64, stream: u64) -> Self {
        let mixed = SplitMix64::new(seed).next_u64() ^ SplitMix64::new(stream).next_u64();
        Self::seed_from_u64(mixed)
    }

    #[cfg(test)]
    fn from_state(s: [u64; 4]) -> Self {
        Self {
            s,
            spare_gaussian: None,
        }
    }

    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        let result = self.s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }

    /// Uniform in `[0, 1)`: the top 53 bits, so every value is an exact multiple of 2^-53.
    #[inline]
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in `[lo, hi)`.
    #[inline]
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next_f64()
    }

    /// Standard normal deviate.
    ///
    /// The polar method rather than Box–Muller: it needs only `ln` and `sqrt` (no `sin`/`cos`),
    /// so fewer libm functions whose last bit could differ between platforms, and it is as fast.
    #[inline]
    pub fn gaussian(&mut self) -> f64 {
        if let Some(spare) = self.spare_gaussian.take() {
            return spare;
        }
        loop {
            let u = 2.0 * self.next_f64() - 1.0;
            let v = 2.0 * self.next_f64() - 1.0;
            let s = u * u + v * v;
            // s == 0 would divide by zero in ln(s)/s; the point (0, 0) carries no direction.
            if s < 1.0 && s > 0.0 {
                let factor = (-2.0 * s.ln() / s).sqrt();
                self.spare_gaussian = Some(v * factor);
                return u * factor;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix64_matches_the_reference_outputs_for_seed_1234567() {
        let mut mix = SplitMix64::new(1_234_567);
        let expected = [
            6_457_827_717_110_365_317,
            3_203_168_211_198_807_973,
            9_817_491_932_198_370_423,
            4_593_380_528_125_082_431,
            16_408_922_859_458_223_821,
        ];
        for e in expected {
            assert_eq!(mix.next_u64(), e);
        }
    }

    #[test]
    fn xoshiro256starstar_matches_the_reference_outputs_for_state_1_2_3_4() {
        let mut rng = Xoshiro256StarStar::from_state([1, 2, 3, 4]);
        let expected = [
            11_520,
            0,
            1_509_978_240,
            1_215_971_899_390_074_240,
            1_216_172_134_540_287_360,
            607_988_272_756_665_600,
            16_172_922_978_634_559_625,
            8_476_171_486_693_032_832,
            10_595_114_339_597_558_777,
            2_904_607_092_377_533_576,
        ];
        for e in expected {
            assert_eq!(rng.next_u64(), e);
        }
    }

    #[test]
    fn uniform_stays_in_the_half_open_unit_interval() {
        let mut rng = Xoshiro256StarStar::seed_from_u64(3);
        for _ in 0..100_000 {
            let u = rng.next_f64();
            assert!((0.0..1.0).contains(&u));
        }
    }

    #[test]
    fn gaussian_has_zero_mean_unit_variance_and_normal_tails() {
        let n = 400_000;
        let mut rng = Xoshiro256StarStar::seed_from_u64(11);
        let (mut sum, mut sum_sq, mut beyond_2) = (0.0, 0.0, 0usize);
        for _ in 0..n {
            let g = rng.gaussian();
            sum += g;
            sum_sq += g * g;
            if g.abs() > 2.0 {
                beyond_2 += 1;
            }
        }
        let nf = n as f64;
        let mean = sum / nf;
        let var = sum_sq / nf - mean * mean;
        // Standard errors for n normal deviates: mean 1/sqrt(n), variance sqrt(2/n), and a
        // binomial count with p = P(|g| > 2) = 0.0455 has sd sqrt(n p (1-p)). All checked at
        // 5 sigma, so a correct generator fails with probability ~1e-6 (and the seed is fixed).
        assert!(mean.abs() < 5.0 / nf.sqrt(), "mean {mean}");
        assert!(
            (var - 1.0).abs() < 5.0 * (2.0 / nf).sqrt(),
            "variance {var}"
        );
        let p = 0.045_500_263_896_358_4;
        let expected = nf * p;
        let sd = (nf * p * (1.0 - p)).sqrt();
        assert!(
            (beyond_2 as f64 - expected).abs() < 5.0 * sd,
            "{beyond_2} beyond 2 sigma, expected {expected}"
        );
    }
}
